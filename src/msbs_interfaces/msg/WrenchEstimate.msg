# The 6-DOF estimator's output (the paper's TD chain per axis: docs/model-6dof.md
# Section 11, "Graph messages"). Per axis x, y, z, pitch, yaw: the estimate the
# controller uses in the next period, f = F_em - M a_hat (on x the paper's f_d_hat,
# positive along -x; on the others minus the load as it acts), and the same estimated
# load as a world-frame geometry_msgs/Wrench, as it acts on the rod about its centre.
std_msgs/Header header
uint64 sample_index          # control step k of the samples it was computed from
string estimator             # "td" (paper, Eqs. 19-24, per axis)
float64[5] estimate          # per axis [N, N, N, N m, N m]; 0 on an axis without a chain
bool[5] estimated            # the axes with a chain (estimate_axes: x alone by default)
bool[5] valid                # per axis: false while its chain's estimate is refused (the last valid one is held)
float64[5] em_force          # F_em per axis: K5's row at the measured pose times the ten measured currents [N, N m]
geometry_msgs/Wrench load    # the estimated load in the world frame [N, N m], from the axes estimated (the others 0)
