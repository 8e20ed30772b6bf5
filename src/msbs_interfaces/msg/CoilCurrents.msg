# The ten coil current-sensor samples of the 6-DOF loop (2 kHz; docs/model-6dof.md
# Section 10, "Graph messages"). Coils 0-9 as docs/model-6dof.md Section 2 numbers them:
# 0 and 9 the x pair, 1-4 the head station, 5-8 the tail station.
std_msgs/Header header
uint64 sample_index          # control step k the samples belong to
float64[10] current          # measured coil currents [A], coil 0 first; NaN where not valid
bool valid                   # false when any coil's sample is dropped or non-finite (the controller then holds its safe output)
