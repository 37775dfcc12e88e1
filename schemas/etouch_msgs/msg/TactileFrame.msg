# One frame of electronic skin, as acquired.
# header.stamp is the acquisition time (the MCAP log_time carries the same instant);
# header.frame_id names the skin patch.
std_msgs/Header header
uint64 sequence           # frame counter of the device; a gap means dropped frames
uint16 rows               # pressure grid rows
uint16 cols               # pressure grid columns
float32[] pressure        # kPa (or the layout's pressure_unit), row-major, rows*cols values
float32[] temperature     # degC, one value per thermal pad (empty when the skin has none)
float32[] electrostatic   # proximity, 0 (nothing near) to 1 (touching), per electrode (empty when none)
