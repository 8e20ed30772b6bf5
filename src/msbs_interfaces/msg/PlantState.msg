# True state of the suspended model (simulator or rig), one message per control step.
std_msgs/Header header
uint64 step              # control step index k (period T_s)
float64 position         # x, rod centre of mass from coil 0's plane [m]
float64 velocity         # dx/dt [m/s]
float64 current          # coil current I [A]
float64 voltage          # coil voltage applied this step, after the chopper limit [V]
float64 em_force         # electromagnetic force F_em(x, I) [N]
float64 disturbance      # external (aerodynamic) disturbance f_d applied [N]
bool in_gap              # false once the rod has left the coil gap
bool current_limited     # true when |I| sits on the coil current limit
