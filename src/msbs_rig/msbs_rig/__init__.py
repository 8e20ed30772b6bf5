"""msbs_rig: the link to a real rig, usable without ROS except for the bridge node.

- `protocol`: the UDP datagrams (docs/rig-protocol.md), their authentication and keys;
- `session`: the handshake's session and the sequence window of each endpoint;
- `link`: the host side (RigLink), as the hardware bridge drives it;
- `emulator`: the rig side on the plant model, with fault injection, and its command line;
- `bridge_node`: the `hardware_bridge` node (rclpy), standing in for plant_sim + ccd_sensor.

Layer rule (docs/architecture.md): protocol, session, link and emulator import msbs_core
and msbs_plant's models only; the bridge node adds msbs_graph. Nothing in the loop's
estimator or controller imports this package.
"""

from msbs_rig.link import LinkConfig, RigLink
from msbs_rig.protocol import Keys, ProtocolError

__all__ = ["Keys", "LinkConfig", "ProtocolError", "RigLink"]
