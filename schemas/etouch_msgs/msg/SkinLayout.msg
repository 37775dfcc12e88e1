# The geometry and channels of one skin patch; written once, at the start of a session.
std_msgs/Header header
string sensor_model          # e.g. "etouch-sim-12x12" or the vendor's model name
uint16 rows                  # pressure grid rows
uint16 cols                  # pressure grid columns
float32 taxel_pitch_mm       # mm between neighbouring taxel centres (regular grids)
float32[] taxel_x_mm         # mm, per taxel row-major; empty for a regular grid
float32[] taxel_y_mm         # mm, per taxel row-major; empty for a regular grid
string pressure_unit         # "kPa", or "raw" for uncalibrated sensor counts
float32 pressure_full_scale  # in pressure_unit; 0 when unknown
string[] temperature_names   # one name per temperature channel
string temperature_unit      # "degC"
string[] electrostatic_names # one name per electrostatic channel
string electrostatic_unit    # "1" (normalised proximity 0-1)
float64 sample_rate_hz       # Hz, nominal frame rate
