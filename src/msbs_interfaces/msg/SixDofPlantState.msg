# True state of the rod in six degrees of freedom (simulator or rig), one message per
# control step (docs/model-6dof.md Sections 5 and 9, "Graph messages").
std_msgs/Header header
uint64 step                  # control step index k (period T_s)
geometry_msgs/Pose pose      # centre of mass [m] and attitude (body to world; the body x axis is the rod's axis, tail to head), world frame
geometry_msgs/Twist twist    # velocity [m/s] and angular velocity [rad/s] of the rod, world frame
float64 pitch                # z-y-x angles of the axis [rad]: pitch (positive: head down) ...
float64 yaw                  # ... and yaw
float64 roll                 # roll [rad]: free, no field torques it (docs Section 4)
float64[10] current          # coil currents I [A], coils 0-9
float64[10] voltage          # coil voltages applied this step, after the chopper limit [V]
geometry_msgs/Wrench em_wrench   # K(pose) I: the coils' force [N] and torque about the centre of mass [N m], world frame
geometry_msgs/Wrench load        # the external (aerodynamic) load applied [N, N m], world frame
float64[5] load_axes         # the same as named: f_d along -x, F_y, F_z [N], M_pitch, M_yaw [N m]
bool in_gap                  # false once the rod has left the gap or reached the lateral stop
bool[10] current_limited     # true where |I| sits on the coil's current limit
