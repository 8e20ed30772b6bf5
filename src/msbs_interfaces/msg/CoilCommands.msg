# The 6-DOF controller's output to the ten coil choppers, with what went into it: the
# allocation's demanded and achieved wrench and its unmet flag (docs/model-6dof.md
# Sections 11-12, "Graph messages"). Coils 0-9 as CoilCurrents; the five wrench axes
# F_x, F_y, F_z [N], tau_pitch, tau_yaw' [N m] (about the rod's pitch axis p and its third
# axis y': docs Eq. 10), the frame the allocation works in (no geometry_msgs/Wrench: roll
# carries no torque and the two torques are in the rod's frame).
uint8 STATUS_OK=0
uint8 STATUS_STALE_INPUT=1      # no fresh sample within the timeout
uint8 STATUS_INVALID_INPUT=2    # an invalid pose axis or coil current, or x outside the gap
uint8 STATUS_ESTOP=3            # e-stop latched; re-arm required
uint8 MODE_NONE=0               # PID only on x
uint8 MODE_VOLTAGE=1            # paper Eq. 25 on x: u = u_PID - k_m f_d_hat (through the x coils' current loop)
uint8 MODE_CURRENT=2            # the x estimate fed to the x pair's current reference
std_msgs/Header header
uint64 sample_index          # control step k this command answers (lockstep handshake)
float64[10] voltage          # coil voltage commands, |u| <= u_max [V]
float64[10] current_reference  # the allocation's current references I* [A]
float64[5] demand            # wrench demanded by the axis loops (F_x, F_y, F_z, tau_p, tau_y')
float64[5] achieved          # wrench the references give (equal to demand unless unmet)
float64[5] compensation      # estimate-based term included per axis (x: V in voltage mode, A in current mode; others N or N m)
bool unmet                   # the demand could not be met within the coils' limits (the axes cut hold their integrators)
bool saturated               # some coil's reference sits on its current limit or voltage headroom
bool safe_output             # true when the controller holds its safe output (0 V on every coil)
uint8 status                 # one of STATUS_*
float64[5] target            # pose reference in force this step (x, y, z [m], pitch, yaw [rad])
uint8 compensation_mode      # one of MODE_* (the x axis's)
