"""Host side of the 6-DOF rig link, protocol version 4 (protocol_dof6.py; no rclpy).

`RigLink6` is `RigLink` (link.py) for ten coils, with the same rules where they apply:
every datagram authenticated and sequence-checked by an `Endpoint6` (the handshake of
session.py), counted by reason when dropped (`received == accepted + dropped`, the one-axis
reasons plus `peer_version` and `wrong_coils`); no accepted SAMPLE for `sample_timeout`:
STALE, and every command sent while not OK is ten 0 V with ENABLE cleared; `estop()`
latches 0 V with ESTOP until `rearm()`, which sends REARM until a sample shows the rig
applied a command sent after it with its `estop` clear; a rig reporting an e-stop it was
not asked for latches the host too; a non-finite voltage goes out as 0 V on that coil
(counted), each coil is clamped to the smaller of the host's and the rig's u_max. A
sample that never came is counted too (`missed_steps`: the steps skipped between two
accepted samples), so a datagram lost or dropped on the way is never silent.

For the 6-DOF hardware bridge still to come (docs/rig-protocol.md, "Version 4"); here it
is what the tests and the bench drive the 6-DOF emulator with.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any, NamedTuple

from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig.link import RIG_DATAGRAMS_PER_PERIOD, LinkConfig, LinkState
from msbs_rig.link_base import LinkBase, drop_reasons

__all__ = ["DROP_REASONS", "RigLink6", "Sent6"]

DROP_REASONS: tuple[str, ...] = drop_reasons(p6.DECODE_REASON)


class Sent6(NamedTuple):
    """What `send_command` put on the wire."""

    voltages: tuple[float, ...]
    flags: int
    reason: str  # ok, clamped, nonfinite, waiting, stale, estop
    seq: int  # -1: not sent (no session yet)


class RigLink6(LinkBase):
    """The host end of a version 4 link: poll() for samples, send_command() per sample.
    The socket, the session, the receive loop and the latch are LinkBase's (ten coils)."""

    def __init__(
        self, config: LinkConfig, keys: rp.Keys, coils: int = p6.COILS, nonce: int | None = None
    ) -> None:
        self.config = config
        self.coils = coils
        period_ns = round(config.control_period * 1e9)
        self.period_ns = period_ns
        self.counters: dict[str, int] = dict.fromkeys(
            ("received", "accepted", "samples", "statuses", *DROP_REASONS), 0
        )
        self.counters.update(
            commands_sent=0,
            commands_unsent=0,
            nonfinite=0,
            clamped=0,
            zeroed=0,
            send_errors=0,
            recv_errors=0,
            missed_steps=0,  # samples that never came: steps skipped between two accepted
        )
        self.rig_u_max = config.u_max
        self.rig_hello: p6.Hello6 | None = None
        self.last_sample: p6.Sample6 | None = None
        self.last_rx_ns = 0
        endpoint = p6.Endpoint6(
            keys,
            rp.ROLE_HOST,
            (p6.Sample6, rp.Status),
            RIG_DATAGRAMS_PER_PERIOD * 1e9 / period_ns,
            nonce,
            round(config.hello_interval * 1e9),
            coils,
        )
        super().__init__(
            (config.bind_address, config.bind_port),
            (config.rig_address, config.rig_port),
            endpoint,
            p6.DECODE_REASON,
        )

    def consistent(self) -> bool:
        """Every datagram received is counted as accepted or by its drop reason."""
        c = self.counters
        return c["received"] == c["accepted"] + sum(c[r] for r in DROP_REASONS)

    def state(self, now_ns: int | None = None) -> LinkState:
        """WAITING (no sample yet), OK, or STALE (none accepted for sample_timeout)."""
        if self.last_sample is None:
            return LinkState.WAITING
        now = time.monotonic_ns() if now_ns is None else now_ns
        late = now - self.last_rx_ns > self.config.sample_timeout * 1e9
        return LinkState.STALE if late else LinkState.OK

    # -- receive ----------------------------------------------------------------------
    def poll(self) -> list[p6.Sample6]:
        """Read what has arrived (at most max_batch datagrams); the accepted samples."""
        now = time.monotonic_ns()
        out: list[p6.Sample6] = self._receive(self.config.max_batch, now)
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        return out

    def _count(self, name: str) -> None:
        self.counters[name] += 1

    def _on_message(self, msg: Any, verdict: str, now: int) -> p6.Sample6 | None:
        if isinstance(msg, p6.Hello6):
            self.rig_hello = msg
            self.rig_u_max = min(self.config.u_max, msg.u_max)
            if verdict is rs.BOUND:
                self._on_resync()
            return None
        if isinstance(msg, rp.Status):
            self.counters["statuses"] += 1
            return None
        assert isinstance(msg, p6.Sample6)
        self.counters["samples"] += 1
        last = self.last_sample
        if last is not None and msg.step > last.step + 1:
            # Lost on the way (or dropped by the rig's own faults): counted, not silent.
            # A step repeated (the rig waiting for a first command) or behind (a new rig
            # session) is no gap.
            self.counters["missed_steps"] += msg.step - last.step - 1
        self.last_sample, self.last_rx_ns = msg, now
        self._on_status(msg.status, msg.command_step)
        return msg

    # -- send -------------------------------------------------------------------------
    def _send_hello(self, now: int) -> None:
        timeout_ns = max(1000, round(self.config.sample_timeout * 1e9))
        self._hello(now, self.period_ns, timeout_ns, self.config.u_max)

    @property
    def last_step(self) -> int:
        """Step of the newest sample, as a step a command can answer (0 before any)."""
        if self.last_sample is None:
            return 0
        return min(self.last_sample.step, rp.NO_STEP - 1)

    @property
    def last_sample_ns(self) -> int:
        """Host clock [ns] at the newest sample's arrival (0 before any)."""
        return self.last_rx_ns

    @property
    def u_max(self) -> float:
        """Each coil's limit: the configured one, lowered by the rig's HELLO (never < 0)."""
        return max(0.0, self.rig_u_max)

    def estop(self, reason: str = "host e-stop") -> None:
        """Latch 0 V on every coil and tell the rig at once (ESTOP) until `rearm()`; the
        first reason is kept."""
        if not self.estopped:
            self._host_latch(reason)
        if self.last_sample is not None:
            self.send_command(self.last_step, (0.0,) * self.coils)

    def _rearm_check(self) -> str:
        """Why the rig's inputs do not allow a re-arm now, or ""."""
        s = self.last_sample
        if self.state() is not LinkState.OK or s is None:
            return "the link is not OK"
        if s.status & (rp.ST_CCD_INVALID | rp.ST_CURRENT_INVALID | rp.ST_OUT_OF_GAP):
            return "the last sample is invalid or out of the gap"
        if s.status & rp.ST_LOCAL_ESTOP:
            return "the rig reports its own e-stop (local_estop)"
        return ""

    def rearm_refusal(self) -> str | None:
        """Why a re-arm is refused now, or None (RigLink.rearm_refusal's rules)."""
        if not self.estopped:
            return "not e-stopped; nothing to re-arm"
        return self._rearm_check() or None

    def rearm(self) -> str:
        """Clear the host latch and send REARM until the rig confirms; why refused, or ""."""
        why = self._rearm_check()
        if why:
            return why
        self.estopped, self.estop_reason = False, ""
        self.rearm_pending, self._rearm_step = True, -1  # confirmed by a REARM's sample
        return ""

    def send_command(self, step: int, voltages: Sequence[float]) -> Sent6:
        """Send the ten voltages answering sample `step`, after the link's rules."""
        c = self.counters
        if len(voltages) != self.coils:
            raise p6.WrongCoils(f"{len(voltages)} coil voltages, this link has {self.coils}")
        flags, reason = rp.CMD_ENABLE, "ok"
        um = self.rig_u_max
        out = [v if math.isfinite(v) else 0.0 for v in voltages]
        if any(not math.isfinite(v) for v in voltages):
            c["nonfinite"] += 1
            reason = "nonfinite"
        if max(out) > um or min(out) < -um:
            out = [um if v > um else -um if v < -um else v for v in out]
            c["clamped"] += 1
            reason = "clamped"
        state = self.state()
        if self.estopped or state is not LinkState.OK:
            out = [0.0] * self.coils
            flags = rp.CMD_ESTOP if self.estopped else 0
            reason = "estop" if self.estopped else state.value
            c["zeroed"] += 1
        else:
            flags |= self._rearm_flags(step)
        cmd = p6.Command6(step, tuple(out), 0, time.monotonic_ns(), flags)
        if not self.endpoint.bound:
            c["commands_unsent"] += 1
            return Sent6(cmd.voltages, flags, reason, -1)
        seq = self._send(cmd)
        c["commands_sent"] += 1
        return Sent6(cmd.voltages, flags, reason, seq)
