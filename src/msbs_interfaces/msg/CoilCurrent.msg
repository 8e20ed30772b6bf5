# Coil current-sensor sample (2 kHz).
std_msgs/Header header
uint64 sample_index      # control step k the sample belongs to
float64 current          # measured coil current [A]; NaN when not valid
bool valid               # false for a dropped or out-of-range sample
