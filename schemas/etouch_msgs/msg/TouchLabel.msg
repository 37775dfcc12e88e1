# A labelled segment of touch (ground truth or annotation).
# header.stamp is the segment start.
uint8 SOURCE_SYNTHETIC = 0
uint8 SOURCE_ANNOTATOR = 1
uint8 SOURCE_IMPORTED = 2
std_msgs/Header header
string class_name         # stress | neutral | comfort | affection
uint8 class_id            # index in the file's label_map metadata
uint64 start_time_ns      # ns, segment start (inclusive)
uint64 end_time_ns        # ns, segment end (exclusive)
uint8 source              # one of SOURCE_*
string gesture            # free text, e.g. "slow stroke" or the source dataset's label
