# Controller output to the coil chopper.
uint8 STATUS_OK=0
uint8 STATUS_STALE_INPUT=1      # no fresh position sample within the timeout
uint8 STATUS_INVALID_INPUT=2    # non-finite or out-of-gap position, or invalid current
uint8 STATUS_ESTOP=3            # e-stop latched; re-arm required
uint8 MODE_NONE=0               # PID only
uint8 MODE_VOLTAGE=1            # paper Eq. 25: u = u_PID - k_m f_d_hat
uint8 MODE_CURRENT=2            # i_ref += k_m' f_d_hat / g(y)
std_msgs/Header header
uint64 sample_index          # control step k this command answers (lockstep handshake)
float64 voltage              # coil voltage command, |u| <= u_max [V]
float64 current_reference    # i_ref from the position loop [A]
float64 compensation         # disturbance compensation term included (V in "voltage" mode, A in "current" mode)
bool saturated               # true when the voltage hit the chopper limit
bool safe_output             # true when the controller holds its safe output (0 V)
uint8 status                 # one of STATUS_*
float64 target               # position reference r in force this step [m]
uint8 compensation_mode      # one of MODE_*
