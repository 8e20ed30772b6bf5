# The hardware bridge's e-stop latch, the one that reaches the coil on a rig
# (docs/bridge.md, "E-stop chain"). Published on /msbs/safety at every change with
# TRANSIENT_LOCAL durability, so a node that starts later (a restarted controller)
# gets the latest state at once.
std_msgs/Header header
bool estopped          # the bridge sends 0 V with ESTOP to the rig until a re-arm
bool rearm_pending     # re-armed; waiting for the rig to confirm it cleared its latch
bool rig_estop         # the rig's last sample reports an e-stop (any)
bool rig_local_estop   # ... its own e-stop (button, interlock), cleared at the rig only
string reason          # why it is latched; empty when not
