"""Every tunable of the rig link, one ParamSpec each (no rclpy): the host side's
(`BRIDGE_PARAMS`: the hardware bridge and its RigLink) and the emulated rig's
(`EMULATOR_PARAMS`: RigEmulator and `rig_emulator`).

`LinkConfig` and `EmulatorConfig` are built from these specs: their defaults are the
specs' defaults and they refuse a value out of a spec's range with the ParamError the
bridge node gives for the same parameter (docs/bridge.md, "Parameters"). A tunable both
ends have (the HELLO period) is one spec in both tables. The coil's limits are the
plant's (`u_max`, `control_period`: msbs.params.PLANT_PARAMS) and the command watchdog's
the plant side's (`command_hold`, `safe_ramp`: msbs.runtime.coil_guard.GUARD_PARAMS),
one range each for the simulated plant, plant_sim, the bridge and the emulated rig.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import socket
from collections.abc import Mapping
from typing import Any

from msbs.params import DEFAULT_PRESET, ParamError, ParamSpec, ParamTable, Value, spec
from msbs_rig import protocol as rp
from msbs_rig.protocol import DEFAULT_HOST_PORT, DEFAULT_RIG_PORT

__all__ = [
    "BRIDGE_PARAMS",
    "EMULATOR_PARAMS",
    "HELLO_INTERVAL",
    "AddressSpec",
    "TextSpec",
    "check_fields",
    "default",
    "pick",
]


@dataclasses.dataclass(frozen=True)
class AddressSpec(ParamSpec):
    """An IPv4 address or host name, checked by resolving it."""

    def range_text(self) -> str:
        """What the value may be, for error messages and the parameter description."""
        return "an IPv4 address or a resolvable host name"

    def check(self, value: object) -> Value:
        """`value` if it is an IPv4 address or resolves to one, else ParamError."""
        bad = ParamError(f"{self.name}={value!r} is not valid: allowed {self.range_text()}")
        if not isinstance(value, str) or not value.strip():
            raise bad
        try:
            ipaddress.IPv4Address(value)
        except ValueError:
            try:
                socket.getaddrinfo(value, None, socket.AF_INET, socket.SOCK_DGRAM)
            except (OSError, UnicodeError):
                raise bad from None
        return value


def _address(name: str, default: str, description: str) -> AddressSpec:
    return AddressSpec(name, "", description, default)


@dataclasses.dataclass(frozen=True)
class TextSpec(ParamSpec):
    """Any string (a path, a node name): checked where it is used, with its own error."""

    def range_text(self) -> str:
        """What the value may be, for error messages and the parameter description."""
        return "a string"


# Both ends send a HELLO this often (docs/rig-protocol.md): one spec for the two.
HELLO_INTERVAL = spec("hello_interval", "s", 1.0, 0.01, 60.0, "period of the HELLO to the peer")

BRIDGE_PARAMS = ParamTable(
    (
        _address(
            "bind_address",
            "127.0.0.1",
            "address the bridge listens on (loopback by default: a rig needs it set)",
        ),
        spec(
            "bind_port",
            "",
            DEFAULT_HOST_PORT,
            0,
            65535,
            "UDP port the bridge listens on (0: any free port)",
        ),
        _address(
            "rig_address",
            "127.0.0.1",
            "the rig's address: commands go there, and only datagrams from it and "
            "rig_port are accepted",
        ),
        spec("rig_port", "", DEFAULT_RIG_PORT, 1, 65535, "the rig's UDP port"),
        spec(
            "sample_timeout",
            "s",
            0.0,
            0.0,
            10.0,
            "no accepted sample for this long: 0 V out, link stale; 0 = auto: 2 control "
            "periods in real time, 0.5 s in lockstep",
        ),
        HELLO_INTERVAL,
        spec(
            "max_batch",
            "",
            256,
            1,
            100000,
            "datagrams read per wake-up, so a flood cannot starve the command path",
        ),
        spec(
            "autostart",
            "",
            True,
            None,
            None,
            "configure and activate at start-up, not waiting for the rig's handshake (the "
            "bridge and the rig start in any order); false: start unconfigured for a "
            "lifecycle manager (msbs run --rig) to drive through ~/change_state",
        ),
        spec(
            "handshake_timeout",
            "s",
            5.0,
            0.1,
            600.0,
            "a managed configure waits this long for the rig's handshake, then fails "
            "naming what came instead (nothing, a wrong key, another address)",
        ),
        TextSpec(
            "key_file",
            "",
            f"the pre-shared rig key (64 hex digits, mode 0600; '' = {rp.DEFAULT_KEY_FILE});"
            " make one with `rig_emulator --make-key PATH`",
            "",
        ),
    )
)

# The emulated rig's own settings (its model is msbs.settings.PLANT_SIDE_TABLE). The
# lockstep wait's upper bound is what a HELLO can carry (protocol.MAX_TIMEOUT_US).
EMULATOR_PARAMS = ParamTable(
    (
        _address("bind", "127.0.0.1", "address the emulated rig listens on"),
        spec("port", "", DEFAULT_RIG_PORT, 0, 65535, "its UDP port (0: any free port)"),
        _address(
            "host_address",
            "127.0.0.1",
            "the host's address: samples go there, commands only from it are accepted",
        ),
        spec("host_port", "", DEFAULT_HOST_PORT, 0, 65535, "the host's UDP port"),
        spec(
            "mode",
            "",
            "realtime",
            None,
            None,
            "realtime: a 2 kHz steady-clock loop; lockstep: each period waits for its command",
            ("realtime", "lockstep"),
        ),
        spec(
            "lockstep_timeout",
            "s",
            0.1,
            1e-3,
            rp.MAX_TIMEOUT_US / 1e6,
            "lockstep: wall time the rig waits for the command of a period, then steps it "
            "with 0 V and the watchdog bit",
        ),
        spec(
            "host_gone",
            "s",
            3.0,
            1e-2,
            86400.0,
            "a bound host silent this long (wall clock) with the coil at 0 V has left: the "
            "rig idles until a host is heard (three of the host's HELLO periods)",
        ),
        spec(
            "silence_at",
            "s",
            0.0,
            0.0,
            1e6,
            "fault injection: when the faults' silence starts, after the run's start",
        ),
        spec("status_interval", "s", 0.1, 1e-3, 60.0, "period of the STATUS to the host"),
        HELLO_INTERVAL,
        spec(
            "round_trip_from",
            "s",
            0.0,
            0.0,
            1e6,
            "plant time from which the round trip is timed (earlier samples are not)",
        ),
    )
)


def default(table: ParamTable, name: str) -> Any:
    """The default of `name` in `table` for the default preset (a dataclass field's)."""
    return table[name].default_for(DEFAULT_PRESET)


def check_fields(config: object, *tables: ParamTable) -> dict[str, Value]:
    """Every field of the dataclass `config` that a spec of `tables` defines, checked
    against that spec (ParamError, a ValueError, names the field, the value and the
    range) and converted to its type: ``field name -> value``."""
    if not dataclasses.is_dataclass(config):
        raise TypeError(f"{type(config).__name__} is not a dataclass")
    out: dict[str, Value] = {}
    for f in dataclasses.fields(config):
        for table in tables:
            if f.name in table:
                out[f.name] = table[f.name].check(getattr(config, f.name))
                break
    return out


def pick(cls: type, values: Mapping[str, object], *tables: ParamTable) -> dict[str, object]:
    """The fields of the dataclass `cls` that `tables` define, taken from `values` (a
    node's resolved parameters, any superset) by name: the keyword arguments of `cls`."""
    names = {f.name for f in dataclasses.fields(cls)}
    return {n: values[n] for t in tables for n in t.names() if n in names and n in values}
