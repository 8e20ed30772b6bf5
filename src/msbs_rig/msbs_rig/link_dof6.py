"""Host side of the 6-DOF rig link, protocol version 4 (protocol_dof6.py; no rclpy).

`RigLink6` is `RigLink` (link.py) for ten coils, with the same rules where they apply:
every datagram authenticated and sequence-checked by an `Endpoint6` (the handshake of
session.py), counted by reason when dropped (`received == accepted + dropped`, the one-axis
reasons plus `peer_version` and `wrong_coils`); no accepted SAMPLE for `sample_timeout`:
STALE, and every command sent while not OK is ten 0 V with ENABLE cleared; `estop()`
latches 0 V with ESTOP until `rearm()`, which sends REARM until a sample shows the rig
applied a command sent after it with its `estop` clear; a rig reporting an e-stop it was
not asked for latches the host too; a non-finite voltage goes out as 0 V on that coil
(counted), each coil is clamped to the smaller of the host's and the rig's u_max.

For the 6-DOF hardware bridge still to come (docs/rig-protocol.md, "Version 4"); here it
is what the tests and the bench drive the 6-DOF emulator with.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import NamedTuple

from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig import udp
from msbs_rig.link import RIG_DATAGRAMS_PER_PERIOD, LinkConfig, LinkState

__all__ = ["DROP_REASONS", "RigLink6", "Sent6"]

DROP_REASONS: tuple[str, ...] = (
    "wrong_source",
    *dict.fromkeys(p6.DECODE_REASON.values()),
    rs.UNBOUND_HELLO,
    rs.OLD_SESSION,
    rs.DUPLICATE,
    rs.OUT_OF_ORDER,
    rs.OUT_OF_WINDOW,
    rs.UNEXPECTED_TYPE,
)


class Sent6(NamedTuple):
    """What `send_command` put on the wire."""

    voltages: tuple[float, ...]
    flags: int
    reason: str  # ok, clamped, nonfinite, waiting, stale, estop
    seq: int  # -1: not sent (no session yet)


class RigLink6:
    """The host end of a version 4 link: poll() for samples, send_command() per sample."""

    def __init__(
        self, config: LinkConfig, keys: rp.Keys, coils: int = p6.COILS, nonce: int | None = None
    ) -> None:
        self.config = config
        self.coils = coils
        period_ns = round(config.control_period * 1e9)
        self.endpoint = p6.Endpoint6(
            keys,
            rp.ROLE_HOST,
            (p6.Sample6, rp.Status),
            RIG_DATAGRAMS_PER_PERIOD * 1e9 / period_ns,
            nonce,
            round(config.hello_interval * 1e9),
            coils,
        )
        self.period_ns = period_ns
        self.counters: dict[str, int] = dict.fromkeys(
            ("received", "accepted", "samples", "statuses", *DROP_REASONS), 0
        )
        self.counters.update(
            commands_sent=0, commands_unsent=0, nonfinite=0, clamped=0, zeroed=0, send_errors=0
        )
        self.refusal = ""  # why the last peer was refused (version or coil count)
        self.rig_u_max = config.u_max
        self.last_sample: p6.Sample6 | None = None
        self.last_rx_ns = 0
        self.estopped = False
        self.estop_reason = ""
        self.rearm_step = -1  # >= 0: re-arming, from the command of this step on
        self.sock = udp.bind(config.bind_address, config.bind_port)
        self.rig = udp.resolve(config.rig_address, config.rig_port)
        self._buf = bytearray(rp.RECV_BUFFER)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (address, port)."""
        return self.sock.getsockname()

    def fileno(self) -> int:
        """The socket's, for select()."""
        return self.sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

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
        out: list[p6.Sample6] = []
        now = time.monotonic_ns()
        for _ in range(self.config.max_batch):
            try:
                n, src = self.sock.recvfrom_into(self._buf)
            except BlockingIOError:
                break
            self.counters["received"] += 1
            s = self._on_datagram(bytes(self._buf[:n]), src, now)
            if s is not None:
                out.append(s)
        if self.endpoint.hello_due(now):
            self._send_hello(now)
        return out

    def _drop(self, reason: str) -> None:
        self.counters[reason] += 1

    def _on_datagram(self, data: bytes, src: tuple[str, int], now: int) -> p6.Sample6 | None:
        if src != self.rig:
            self._drop("wrong_source")
            return None
        ep = self.endpoint
        try:
            msg = ep.decode(data)
        except rp.ProtocolError as e:
            reason = p6.DECODE_REASON[type(e)]
            if reason == "peer_version":
                self.refusal = str(e)
            self._drop(reason)
            return None
        verdict = ep.receive(msg, now)
        if verdict == p6.WRONG_COILS:
            self.refusal = ep.refusal
            self._drop(p6.WRONG_COILS)
            return None
        if verdict not in (rs.ACCEPTED, rs.BOUND):
            self._drop(verdict)
            return None
        self.counters["accepted"] += 1
        if isinstance(msg, p6.Hello6):
            self.rig_u_max = min(self.config.u_max, msg.u_max)
            if verdict is rs.BOUND and self.rearm_step >= 0:
                self._latch("rig restarted during a re-arm: re-arm again")
            return None
        if isinstance(msg, rp.Status):
            self.counters["statuses"] += 1
            return None
        assert isinstance(msg, p6.Sample6)
        return self._on_sample(msg, now)

    def _on_sample(self, s: p6.Sample6, now: int) -> p6.Sample6:
        self.counters["samples"] += 1
        self.last_sample, self.last_rx_ns = s, now
        if self.rearm_step >= 0:
            if s.status & rp.ST_LOCAL_ESTOP:
                self._latch("rig reports its own e-stop (local_estop)")
            elif s.command_step != rp.NO_STEP and s.command_step >= self.rearm_step:
                if s.status & rp.ST_ESTOP:
                    self._latch("rig kept its e-stop after REARM")
                else:
                    self.rearm_step = -1  # confirmed
        elif s.status & rp.ST_ESTOP and not self.estopped:
            self._latch("rig reported e-stop")
        return s

    def _latch(self, reason: str) -> None:
        self.estopped, self.estop_reason, self.rearm_step = True, reason, -1

    # -- send -------------------------------------------------------------------------
    def _send_hello(self, now: int) -> None:
        timeout_us = max(1, round(self.config.sample_timeout * 1e6))
        h = self.endpoint.hello(0, self.period_ns, timeout_us, self.config.u_max, now_ns=now)
        _, data = self.endpoint.encode_next(h)
        self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.rig)
        except OSError:
            self.counters["send_errors"] += 1

    def estop(self) -> None:
        """Latch 0 V on every coil and tell the rig at once (ESTOP) until `rearm()`."""
        if not self.estopped:
            self._latch("host e-stop")
        if self.last_sample is not None:
            self.send_command(self.last_sample.step, (0.0,) * self.coils)

    def rearm(self) -> str:
        """Clear the host latch and send REARM until the rig confirms; why refused, or ""."""
        s = self.last_sample
        if self.state() is not LinkState.OK or s is None:
            return "the link is not OK"
        if s.status & (rp.ST_CCD_INVALID | rp.ST_CURRENT_INVALID | rp.ST_OUT_OF_GAP):
            return "the last sample is invalid or out of the gap"
        if s.status & rp.ST_LOCAL_ESTOP:
            return "the rig reports its own e-stop (local_estop)"
        self.estopped, self.estop_reason, self.rearm_step = False, "", s.step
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
        elif self.rearm_step >= 0:
            flags |= rp.CMD_REARM
        cmd = p6.Command6(step, tuple(out), 0, time.monotonic_ns(), flags)
        if not self.endpoint.bound:
            c["commands_unsent"] += 1
            return Sent6(cmd.voltages, flags, reason, -1)
        seq, data = self.endpoint.encode_next(cmd)
        self._sendto(data)
        c["commands_sent"] += 1
        return Sent6(cmd.voltages, flags, reason, seq)
