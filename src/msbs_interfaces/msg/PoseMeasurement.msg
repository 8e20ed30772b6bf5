# C1 pose sample of the 6-DOF loop (2 kHz; docs/model-6dof.md Section 10, "Graph messages").
# Five axes in the loop's order (msbs.sixdof.controller.AXES): x, y, z, pitch, yaw. Roll is
# not measured (an axisymmetric rod does not show it), so the sample is no
# geometry_msgs/Pose: a quaternion would have to invent a roll.
std_msgs/Header header
uint64 sample_index          # control step k the sample belongs to
geometry_msgs/Point position # measured x, y, z of the rod's centre [m] (world frame); NaN where not valid
float64 pitch                # measured pitch of the rod's axis [rad] (z-y-x angles; positive: head down); NaN when not valid
float64 yaw                  # measured yaw [rad]; NaN when not valid
bool[5] valid                # per axis x, y, z, pitch, yaw: false for a dropped or non-finite sample
