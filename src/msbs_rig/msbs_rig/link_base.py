"""The host side's UDP plumbing, shared by the one-axis and the 6-DOF rig links (no rclpy).

`LinkBase` is what `RigLink` (link.py, protocol version 3, one coil) and `RigLink6`
(link_dof6.py, version 4, ten coils) have in common: the socket and the rig it talks to
(datagrams from any other address dropped), the session endpoint of the handshake
(session.py, the codec's: `rs.Endpoint` or `protocol_dof6.Endpoint6`), the receive loop
that counts every datagram received as accepted or by its drop reason (`poll`), the
host's HELLO, and the e-stop latch with its re-arm: a REARM is confirmed only by a sample
of a command sent after it with the rig's `estop` clear; the rig's own e-stop latches
the host and is never answered with REARM; a rig restart (a new session) during a re-arm
latches again; an e-stop the rig reports by itself latches the host too.

The differences are the coil count and the codec, and how each keeps its counters (the
one-axis link a LinkCounters, the 6-DOF one a dict): `_count` is the one place a counter
is raised.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any, Self

from msbs_rig import protocol as rp
from msbs_rig import protocol_dof6 as p6
from msbs_rig import session as rs
from msbs_rig import udp

__all__ = ["LinkBase", "drop_reasons"]


def drop_reasons(decode_reason: Mapping[type, str]) -> tuple[str, ...]:
    """Every reason a link drops a datagram for, one counter each: the wrong source, the
    decode errors (`decode_reason`'s, in order, each once) and session.py's verdicts."""
    return (
        "wrong_source",
        *dict.fromkeys(decode_reason.values()),
        rs.UNBOUND_HELLO,
        rs.OLD_SESSION,
        rs.DUPLICATE,
        rs.OUT_OF_ORDER,
        rs.OUT_OF_WINDOW,
        rs.UNEXPECTED_TYPE,
    )


class LinkBase:
    """One UDP socket to one rig, its session and the host's e-stop latch (module doc).

    A subclass passes its endpoint and its decode errors' drop reasons, and provides
    `_count` and `_on_message` (what an accepted datagram means to it)."""

    def __init__(
        self,
        bind: tuple[str, int],
        rig: tuple[str, int],
        endpoint: rs.SessionEndpoint[Any, Any],
        decode_reason: Mapping[type, str],
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.endpoint = endpoint
        self.decode_reason = decode_reason
        self.clock = clock
        self.rig = udp.resolve(*rig)
        self.refusal = ""  # why the last peer was refused (version or coil count)
        self.estopped = False
        self.estop_reason = ""
        self.rearm_pending = False  # re-arming: REARM goes out until the rig confirms
        self._rearm_step = -1  # >= 0: the first step a REARM answered
        self._buf = bytearray(rp.RECV_BUFFER)
        self._view = memoryview(self._buf)
        self.sock = udp.bind(*bind)

    # -- what a subclass provides -------------------------------------------------------
    def _count(self, name: str) -> None:
        """Raise counter `name` by one."""
        raise NotImplementedError

    def _on_message(self, msg: Any, verdict: str, now: int) -> Any:
        """An accepted (or binding) datagram; the sample to return from poll(), or None."""
        raise NotImplementedError

    def _on_rig_latch(self) -> None:
        """The rig latched the host (an e-stop it reported, a restart in a re-arm)."""

    # -- socket -------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound (address, port); port is the real one when bind_port was 0."""
        return self.sock.getsockname()

    def fileno(self) -> int:
        """The socket's descriptor, for select()."""
        return self.sock.fileno()

    def close(self) -> None:
        """Close the socket (nothing is sent: send 0 V first for that)."""
        self.sock.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def nonce(self) -> int:
        """This host run's handshake nonce."""
        return self.endpoint.nonce

    @property
    def bound(self) -> bool:
        """True once the handshake with the rig gave a session key."""
        return self.endpoint.bound

    # -- receive ------------------------------------------------------------------------
    def _receive(self, max_batch: int, now: int) -> list[Any]:
        """Read every pending datagram (up to max_batch), each counted as received and as
        accepted or by its drop reason; the samples `_on_message` returned, in order."""
        out: list[Any] = []
        sock, buf, view, rig, ep = self.sock, self._buf, self._view, self.rig, self.endpoint
        count = self._count
        for _ in range(max_batch):
            try:
                n, src = sock.recvfrom_into(buf)
            except BlockingIOError:
                break
            except OSError:
                count("recv_errors")
                break
            count("received")
            if src != rig:
                count("wrong_source")
                continue
            try:
                msg = ep.decode(view[:n])
            except rp.ProtocolError as e:
                reason = self.decode_reason[type(e)]
                if reason == "peer_version":
                    self.refusal = str(e)
                count(reason)
                continue
            verdict = ep.receive(msg, now)
            if verdict == p6.WRONG_COILS:  # only a version 4 endpoint says so
                self.refusal = getattr(ep, "refusal", "")
                count(p6.WRONG_COILS)
                continue
            if verdict is not rs.ACCEPTED and verdict is not rs.BOUND:
                count(verdict)
                continue
            count("accepted")
            s = self._on_message(msg, verdict, now)
            if s is not None:
                out.append(s)
        return out

    # -- the latch ----------------------------------------------------------------------
    def _latch(self, reason: str) -> None:
        """An e-stop the rig caused (reported, or restarted during a re-arm)."""
        self.estopped = True
        self.estop_reason = reason
        self.rearm_pending = False
        self._rearm_step = -1
        self._on_rig_latch()

    def _on_resync(self) -> None:
        """The rig restarted (a new session): its step counter and its latch are new, so
        a re-arm under way cannot be confirmed by it; the host latches again."""
        if self.rearm_pending:
            self._host_latch("rig restarted during a re-arm: re-arm again")

    def _on_status(self, status: int, command_step: int) -> None:
        """A sample's status bits and the command step it applied, on the latch."""
        if status & rp.ST_LOCAL_ESTOP:
            # The rig's own stop: never re-armed from here, and never answered with REARM.
            if not self.estopped or self.rearm_pending:
                self._latch("rig reports its own e-stop (local_estop)")
        elif self.rearm_pending:
            # Cleared only once the rig has applied a command sent after the re-arm.
            if command_step != rp.NO_STEP and command_step >= self._rearm_step >= 0:
                if status & rp.ST_ESTOP:
                    self._latch("rig kept its e-stop after REARM")
                else:
                    self.rearm_pending = False
        elif status & rp.ST_ESTOP and not self.estopped:
            self._latch("rig reported e-stop")

    def _host_latch(self, reason: str) -> None:
        """The host's own e-stop: 0 V with ESTOP until a re-arm (the first reason kept
        by the caller)."""
        self.estopped = True
        self.estop_reason = reason
        self.rearm_pending = False
        self._rearm_step = -1

    def _rearm_flags(self, step: int) -> int:
        """CMD_REARM while re-arming and not latched; the first such step is kept."""
        if self.rearm_pending and not self.estopped:
            if self._rearm_step < 0:
                self._rearm_step = step
            return rp.CMD_REARM
        return 0

    # -- send ---------------------------------------------------------------------------
    def _send(self, msg: Any) -> int:
        """Number, tag and send `msg`; its sequence number."""
        seq, data = self.endpoint.encode_next(msg)
        try:
            self.sock.sendto(data, self.rig)
        except OSError:
            self._count("send_errors")
        return seq

    def _hello(self, now: int, period_ns: int, timeout_ns: int, u_max: float) -> None:
        """The host's HELLO (its period, sample timeout and u_max)."""
        self._send(
            self.endpoint.hello(
                0, period_ns, max(1, timeout_ns // 1000), u_max, stamp_ns=now, now_ns=now
            )
        )
