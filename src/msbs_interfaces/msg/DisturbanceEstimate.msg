# Output of the disturbance estimator (TD of the paper, or the LESO).
std_msgs/Header header
uint64 sample_index          # control step k of the measurement it was computed from
string estimator             # "td" (paper, Eqs. 19-24) or "leso" (Gao's extended state observer)
float64 position_filtered    # filtered position x1_hat [m]
float64 velocity             # velocity estimate x2_hat [m/s]
float64 acceleration         # acceleration estimate a_hat [m/s^2]
float64 em_force_estimate    # F_em_hat = g(y) I_meas [N]
float64 disturbance_estimate # f_d_hat [N]
bool valid                   # false while the estimator has no finite input
