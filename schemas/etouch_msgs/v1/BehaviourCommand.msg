# A robot behaviour command decided from the emotion stream.
# header.stamp is the decision time (the end of the window it answers).
std_msgs/Header header
string emotion                # emotion the command answers (after hysteresis)
float32 confidence            # 0-1, smoothed confidence in that emotion
float32 grip_force_n          # N, commanded grip force (rate-limited, within the hard limit)
float32 response_delay_s      # s, delay before the robot responds
float32 interaction_intensity # 0-1, overall intensity of the robot's response
string gesture                # social gesture, see the README's behaviour table
