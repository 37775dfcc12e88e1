# A robot behaviour command decided from the class stream (format 2; format 1 named the fields
# class_name and response "emotion" and "gesture": same bytes).
# header.stamp is the decision time (the end of the window it answers).
std_msgs/Header header
string class_name             # class the command answers (after hysteresis)
float32 confidence            # 0-1, smoothed confidence in that class
float32 grip_force_n          # N, commanded grip force (rate-limited, within the hard limit)
float32 response_delay_s      # s, delay before the robot responds
float32 interaction_intensity # 0-1, overall intensity of the robot's response
string response               # the robot's response (the behaviour map's entry), e.g. "hold_still"
