"""Host side of the rig link: UDP socket, validation, staleness and e-stop (no rclpy).

The `hardware_bridge` node is a thin wrapper over `RigLink`: it calls `poll()` from a
fast timer and publishes the samples it returns, forwards each controller command with
`send_command(step, voltage)`, and maps `state`, `estopped` and `diagnostics()` onto its
status fields and /diagnostics. Everything that decides whether a datagram is trusted
or what voltage leaves the host lives here, so it is tested without ROS.

Safety rules enforced here, not left to the caller:
- every datagram is authenticated (protocol.py: keyed BLAKE2s with the pre-shared key,
  session keys from the handshake of session.py); one that fails to decode or
  authenticate, comes from another address, belongs to no or another session, repeats
  a sequence number, is older than the newest accepted or further ahead than the rig
  can have sent is counted by reason and dropped;
- no accepted SAMPLE for `sample_timeout` -> state STALE, and every command sent while
  not OK is 0 V with ENABLE cleared; back to OK on the next accepted sample;
- `estop()` latches 0 V (and the rig's latch) until `rearm()`; an e-stop the rig
  reports by itself latches the host too. `rearm()` is refused while the link is not OK,
  the last sample is invalid or the rig reports its own (local) e-stop; REARM is never
  sent while the rig reports one, and a rig restart (new session) during a re-arm ends
  it with the host latched again;
- a command is clamped to the smaller of the configured and the rig-announced u_max; a
  non-finite command is replaced by 0 V and counted.
"""

from __future__ import annotations

import enum
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

from msbs.params import PLANT_PARAMS
from msbs_rig import protocol as rp
from msbs_rig import session as rs
from msbs_rig.link_base import LinkBase, drop_reasons
from msbs_rig.params import BRIDGE_PARAMS, check_fields, default, pick
from msbs_rig.protocol import DEFAULT_HOST_PORT, DEFAULT_RIG_PORT

__all__ = [
    "AUTO_TIMEOUT_LOCKSTEP",
    "AUTO_TIMEOUT_PERIODS",
    "CONTROL_PERIOD",
    "DECODE_REASON",
    "DEFAULT_HOST_PORT",
    "DEFAULT_RIG_PORT",
    "DROP_REASONS",
    "LinkConfig",
    "LinkCounters",
    "LinkState",
    "RigLink",
    "Sent",
]

# The default T_s [s] (the plant table's).
CONTROL_PERIOD: float = default(PLANT_PARAMS, "control_period")


class LinkState(enum.Enum):
    """Whether the rig's samples arrive (`RigLink.state`)."""

    WAITING = "waiting"  # no sample accepted yet
    OK = "ok"
    STALE = "stale"  # no sample accepted for sample_timeout


# The specs of LinkConfig's fields: the bridge's own and the plant's coil limits (u_max:
# the chopper's supply, at most 110 V on this project's rigs; docs/bridge.md, "u_max").
_LINK_TABLES = (BRIDGE_PARAMS, PLANT_PARAMS)
# sample_timeout = 0 (auto) picks these: the rig waits for the host in lockstep, so there
# a late sample means a slow host, not a lost rig; real time gets 2 control periods.
AUTO_TIMEOUT_PERIODS = 2
AUTO_TIMEOUT_LOCKSTEP = 0.5  # [s], above the emulator's 0.1 s lockstep timeout


@dataclass(frozen=True)
class LinkConfig:
    """Where the host listens, where the rig is, and the link's limits: each field the
    ParamSpec of its name (BRIDGE_PARAMS, PLANT_PARAMS: defaults, units and ranges
    there), checked at construction (ParamError, a ValueError, naming the field, its
    value and its range). ``sample_timeout`` 0 is the spec's "auto", resolved here with
    ``lockstep`` and ``control_period``: the config holds the timeout the link applies."""

    bind_address: str = default(BRIDGE_PARAMS, "bind_address")
    bind_port: int = default(BRIDGE_PARAMS, "bind_port")  # 0: any free port (tests)
    rig_address: str = default(BRIDGE_PARAMS, "rig_address")
    rig_port: int = default(BRIDGE_PARAMS, "rig_port")
    sample_timeout: float = default(BRIDGE_PARAMS, "sample_timeout")  # [s], 0: auto
    u_max: float = default(PLANT_PARAMS, "u_max")  # [V], host side; a rig HELLO only lowers it
    hello_interval: float = default(BRIDGE_PARAMS, "hello_interval")  # [s]
    max_batch: int = default(BRIDGE_PARAMS, "max_batch")  # datagrams read per poll
    control_period: float = CONTROL_PERIOD  # [s], the rig's T_s: paces the sequence window
    lockstep: bool = False  # the rig waits for each command (the auto sample_timeout)

    def __post_init__(self) -> None:
        for name, value in check_fields(self, *_LINK_TABLES).items():
            object.__setattr__(self, name, value)  # as its spec's type (an int u_max: float)
        if self.sample_timeout == 0.0:
            auto = (
                AUTO_TIMEOUT_LOCKSTEP
                if self.lockstep
                else AUTO_TIMEOUT_PERIODS * self.control_period
            )
            object.__setattr__(self, "sample_timeout", auto)

    @classmethod
    def from_values(cls, values: Mapping[str, object], lockstep: bool = False) -> LinkConfig:
        """The config of a node's resolved parameters `values` (any superset: the
        hardware bridge's), each field by its parameter's name, checked."""
        make: Callable[..., LinkConfig] = cls  # the fields' types: checked in __post_init__
        return make(**pick(cls, values, *_LINK_TABLES), lockstep=lockstep)


# Drop reasons, one counter each; decode errors map by exception class, the others are
# session.py's verdicts.
DECODE_REASON: dict[type, str] = {
    rp.Truncated: "truncated",
    rp.Oversized: "oversized",
    rp.BadMagic: "bad_magic",
    rp.BadVersion: "bad_version",
    rp.BadType: "bad_type",
    rp.NoSession: "no_session",
    rp.BadTag: "bad_tag",
    rp.BadValue: "bad_value",
}
DROP_REASONS: tuple[str, ...] = drop_reasons(DECODE_REASON)
# The most datagrams per control period a rig sends (sample, status, hello, a duplicate):
# the sequence window's pace.
RIG_DATAGRAMS_PER_PERIOD = 4


@dataclass
class LinkCounters:
    """received == accepted + sum of the drop counters, always (see `consistent`)."""

    received: int = 0
    accepted: int = 0
    samples: int = 0
    hellos: int = 0
    statuses: int = 0
    wrong_source: int = 0
    truncated: int = 0
    oversized: int = 0
    bad_magic: int = 0
    bad_version: int = 0
    bad_type: int = 0
    no_session: int = 0
    bad_tag: int = 0
    bad_value: int = 0
    unbound_hello: int = 0
    old_session: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    out_of_window: int = 0
    unexpected_type: int = 0
    recv_errors: int = 0  # socket errors (not datagrams)
    resyncs: int = 0  # a new session with a restarted rig
    stale_events: int = 0
    recoveries: int = 0
    commands_sent: int = 0
    commands_unsent: int = 0  # before the handshake: no session key to send them with
    commands_clamped: int = 0
    commands_nonfinite: int = 0
    commands_zeroed: int = 0  # sent as 0 V because of STALE/WAITING or e-stop
    send_errors: int = 0
    estops: int = 0
    rig_estops: int = 0  # e-stops the rig reported without the host asking

    @property
    def dropped(self) -> int:
        """Datagrams dropped, for every reason."""
        return sum(getattr(self, r) for r in DROP_REASONS)

    def consistent(self) -> bool:
        """True if every datagram received is counted as accepted or by its drop reason."""
        return self.received == self.accepted + self.dropped

    def as_dict(self) -> dict[str, int]:
        """Counter name -> value."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


class Sent(NamedTuple):
    """What `send_command` actually put on the wire."""

    voltage: float
    flags: int
    reason: str  # ok, clamped, nonfinite, waiting, stale, estop
    seq: int  # -1: not sent (no session yet)


class RigLink(LinkBase):
    """One UDP socket to one rig. Not thread-safe: call it from one executor thread. The
    socket, the session, the receive loop and the latch are LinkBase's (one coil,
    protocol version 3)."""

    def __init__(
        self,
        config: LinkConfig | None = None,
        keys: rp.Keys | None = None,
        clock: Callable[[], int] = time.monotonic_ns,
        on_state: Callable[[LinkState, LinkState], None] | None = None,
        nonce: int | None = None,
    ) -> None:
        """`keys`: from the pre-shared key (rp.Keys(rp.load_key(path))); required."""
        if keys is None:
            raise ValueError("RigLink needs the rig key: keys=rp.Keys(rp.load_key(path))")
        self.config = cfg = config or LinkConfig()
        self.on_state = on_state
        self.counters = LinkCounters()
        self.timeout_ns = round(cfg.sample_timeout * 1e9)
        self.state = LinkState.WAITING
        self.last_sample: rp.Sample | None = None
        self.last_sample_ns = 0  # host clock at its arrival
        self.rig_hello: rp.Hello | None = None
        self.rig_status: rp.Status | None = None
        endpoint = rs.Endpoint(
            keys,
            rp.ROLE_HOST,
            (rp.Sample, rp.Status),
            RIG_DATAGRAMS_PER_PERIOD / cfg.control_period,
            nonce,
            round(cfg.hello_interval * 1e9),
        )
        super().__init__(
            (cfg.bind_address, cfg.bind_port),
            (cfg.rig_address, cfg.rig_port),
            endpoint,
            DECODE_REASON,
            clock,
        )
        self._send_hello(self.clock())

    def reconfigure(
        self, sample_timeout: float, hello_interval: float, u_max: float, max_batch: int
    ) -> None:
        """Change the limits a running link may change (the bridge's run-time parameters);
        the addresses and the control period stay. ValueError if a value is out of range."""
        self.config = cfg = replace(
            self.config,
            sample_timeout=sample_timeout,
            hello_interval=hello_interval,
            u_max=u_max,
            max_batch=max_batch,
        )
        self.timeout_ns = round(cfg.sample_timeout * 1e9)
        self.endpoint.hello_interval_ns = round(cfg.hello_interval * 1e9)

    @property
    def u_max(self) -> float:
        """Effective chopper limit: the configured one, lowered by the rig's HELLO.

        Never negative: a HELLO announcing u_max <= 0 allows 0 V only (a negative limit
        would otherwise turn the clamp into a sign flip to |u_max|).
        """
        if self.rig_hello is not None:
            return max(0.0, min(self.config.u_max, self.rig_hello.u_max))
        return self.config.u_max

    @property
    def last_step(self) -> int:
        """Step of the newest sample, as a step a command can answer: a rig that sends
        step 2^64-1 (the wire's "no step") gets 2^64-2, so estop() never raises."""
        if self.last_sample is None:
            return 0
        return min(self.last_sample.step, rp.NO_STEP - 1)

    # -- receive --------------------------------------------------------------------
    def poll(self) -> list[rp.Sample]:
        """Read every pending datagram (up to max_batch); return accepted samples in order."""
        out: list[rp.Sample] = self._receive(self.config.max_batch, self.clock())
        now = self.clock()
        if out:
            self.last_sample_ns = now
        self.update(now)
        return out

    def _count(self, name: str) -> None:
        c = self.counters
        setattr(c, name, getattr(c, name) + 1)

    def _on_message(self, msg: Any, verdict: str, now: int) -> rp.Sample | None:
        c = self.counters
        if isinstance(msg, rp.Sample):
            c.samples += 1
            self.last_sample = msg
            self._on_status(msg.status, msg.command_step)
            return msg
        if isinstance(msg, rp.Hello):
            c.hellos += 1
            self.rig_hello = msg
            if verdict is rs.BOUND and self.endpoint.sessions > 1:
                c.resyncs += 1
                self._on_resync()
        elif isinstance(msg, rp.Status):
            c.statuses += 1
            self.rig_status = msg
        return None

    def _on_rig_latch(self) -> None:
        self.counters.rig_estops += 1

    def update(self, now: int | None = None) -> LinkState:
        """Re-evaluate staleness at `now` (host clock ns); poll() calls it."""
        now = self.clock() if now is None else now
        old = self.state
        if self.last_sample is None:
            new = LinkState.WAITING
        elif now - self.last_sample_ns > self.timeout_ns:
            new = LinkState.STALE
        else:
            new = LinkState.OK
        if new is not old:
            self.state = new
            if new is LinkState.STALE:
                self.counters.stale_events += 1
            elif old is LinkState.STALE:
                self.counters.recoveries += 1
            if self.on_state is not None:
                self.on_state(old, new)
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        return new

    # -- send -----------------------------------------------------------------------
    def send_command(self, step: int, voltage: float) -> Sent:
        """Send the voltage answering sample `step`; returns what was actually sent."""
        if not isinstance(step, int) or not 0 <= step <= rp.NO_STEP - 1:
            raise ValueError(f"step={step!r} is out of range: allowed [0, 2^64 - 2]")
        c = self.counters
        now = self.clock()
        self.update(now)
        finite = isinstance(voltage, (int, float)) and math.isfinite(voltage)
        if not finite:
            c.commands_nonfinite += 1
        flags = 0
        if self.estopped:
            v, reason, flags = 0.0, "estop", rp.CMD_ESTOP
        elif self.state is not LinkState.OK:
            v, reason = 0.0, self.state.value
        elif not finite:
            v, reason = 0.0, "nonfinite"
        else:
            um = self.u_max
            v = float(voltage)
            reason = "ok"
            if v > um or v < -um:
                v = um if v > 0 else -um
                reason = "clamped"
                c.commands_clamped += 1
            flags = rp.CMD_ENABLE
        if reason in ("estop", "waiting", "stale"):
            c.commands_zeroed += 1
        flags |= self._rearm_flags(step)
        if not self.endpoint.bound:
            c.commands_unsent += 1
            return Sent(v, flags, reason, -1)
        seq = self._send(rp.Command(step, v, 0, now, flags))
        c.commands_sent += 1
        return Sent(v, flags, reason, seq)

    def estop(self, reason: str = "requested") -> None:
        """Latch 0 V here and in the rig until `rearm()`; sends the e-stop at once."""
        if not self.estopped:
            self.counters.estops += 1
        self._host_latch(reason)
        self.send_command(self.last_step, 0.0)

    def rearm_refusal(self) -> str | None:
        """Why a re-arm is refused now, or None: the rig's inputs must be valid and the
        rig must not report its own e-stop (docs/bridge.md, "E-stop chain")."""
        if not self.estopped:
            return "not e-stopped; nothing to re-arm"
        if self.state is not LinkState.OK:
            return f"link {self.state.value}: no fresh valid sample from the rig"
        s = self.last_sample
        assert s is not None  # state OK
        if s.status & rp.ST_LOCAL_ESTOP:
            return "the rig reports its own e-stop (local_estop): clear it at the rig first"
        bad = s.status & (rp.ST_CCD_INVALID | rp.ST_CURRENT_INVALID | rp.ST_OUT_OF_GAP)
        if bad:
            return "the rig's last sample is not valid: " + ",".join(rp.status_names(bad))
        return None

    def rearm(self) -> bool:
        """Clear the e-stop latch; the next commands carry REARM until the rig confirms.

        Returns False (and changes nothing) when `rearm_refusal()` gives a reason.
        """
        if self.rearm_refusal() is not None:
            return False
        self.estopped = False
        self.estop_reason = ""
        self.rearm_pending = True
        self._rearm_step = -1
        return True

    def _send_hello(self, now: int) -> None:
        cfg = self.config
        self._hello(now, round(cfg.control_period * 1e9), self.timeout_ns, cfg.u_max)

    # -- reporting ------------------------------------------------------------------
    def diagnostics(self) -> dict[str, str]:
        """Flat key/value view for diagnostic_msgs/KeyValue."""
        d = {
            "state": self.state.value,
            "estopped": str(self.estopped).lower(),
            "estop_reason": self.estop_reason,
            "u_max": f"{self.u_max:g}",
            "rig": f"{self.rig[0]}:{self.rig[1]}",
            "session": "bound" if self.endpoint.bound else "handshake",
            "rearm_pending": str(self.rearm_pending).lower(),
        }
        if self.last_sample is not None:
            d["last_step"] = str(self.last_sample.step)
            d["rig_status"] = ",".join(rp.status_names(self.last_sample.status)) or "none"
        d.update({k: str(v) for k, v in self.counters.as_dict().items()})
        return d
