# The SNN's emotion estimate for one window.
# header.stamp is the window end (the MCAP log_time carries the same instant).
std_msgs/Header header
uint64 window_start_ns    # ns, first instant the window covers
uint64 window_end_ns      # ns, end of the window (exclusive)
string class_name         # stress | neutral | comfort | affection
uint8 class_id            # index into class_names
float32 confidence        # 0-1, probability of class_name
string[] class_names      # order of probabilities
float32[] probabilities   # 0-1 per class, sums to 1
string model_id           # id of the model that made the estimate
