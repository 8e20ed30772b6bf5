# CCD line-sensor position sample (2 kHz).
std_msgs/Header header
uint64 sample_index      # control step k the sample belongs to
float64 position         # measured x [m]; NaN when not valid
bool valid               # false for a dropped or out-of-range sample
