"""msbs_rig: the link to a real rig, usable without ROS except for the bridge node.

- `protocol`: the UDP datagrams (docs/rig-protocol.md), their authentication and keys;
- `session`: the handshake's session and the sequence window of each endpoint;
- `udp`: the socket both ends open (address resolution, non-blocking bind);
- `link`: the host side (RigLink), as the hardware bridge drives it;
- `faults`: the emulator's fault injection (FaultConfig, FaultInjector, TxQueue);
- `emulator`: the rig side on the plant model (RigEmulator);
- `emulator_cli`: its command line, `rig_emulator`;
- `bridge_node`: the `hardware_bridge` node (rclpy), standing in for plant_sim + ccd_sensor.

Layer rule (docs/architecture.md): protocol, session, udp, link, faults, emulator and
emulator_cli import msbs and msbs_plant's models only; the bridge node adds
msbs_graph. Nothing in the loop's estimator or controller imports this package.
"""

from msbs_rig.emulator import EmulatorConfig, RigEmulator
from msbs_rig.faults import FaultConfig
from msbs_rig.link import LinkConfig, LinkState, RigLink
from msbs_rig.protocol import Keys, ProtocolError

__all__ = [
    "EmulatorConfig",
    "FaultConfig",
    "Keys",
    "LinkConfig",
    "LinkState",
    "ProtocolError",
    "RigEmulator",
    "RigLink",
]
