"""The handshake and session rules (rig_session.Endpoint), and the 100,000-datagram fuzz:
forged, replayed, reordered, truncated, altered and far-future datagrams between two
endpoints across peer restarts, with the receiver's counters adding up."""

from __future__ import annotations

import random
import time
from collections import Counter

import pytest
from rig_doubles import KEYS, OTHER_KEYS, RATE

from msbs_rig import protocol as rp
from msbs_rig import session as rs

HOST, RIG = 0x2222, 0x1111


def host(nonce: int = HOST) -> rs.Endpoint:
    return rs.Endpoint(KEYS, rp.ROLE_HOST, (rp.Sample, rp.Status), RATE, nonce)


def rig(nonce: int = RIG) -> rs.Endpoint:
    return rs.Endpoint(KEYS, rp.ROLE_RIG, (rp.Command,), RATE, nonce)


class Wire:
    """Sequence numbers per sender; encode with the sender, deliver to the receiver."""

    def __init__(self) -> None:
        self.seq: dict[int, int] = {}

    def hello(self, ep: rs.Endpoint) -> bytes:
        seq = self.seq.get(id(ep), 0)
        self.seq[id(ep)] = seq + 1
        if ep.role == rp.ROLE_RIG:
            return ep.encode(ep.hello(0, 500_000, 1000, 110.0, 50.0, 0.0, 0.312, seq))
        return ep.encode(ep.hello(0, 500_000, 1000, 110.0, seq=seq))

    def sample(self, ep: rs.Endpoint, step: int, seq: int | None = None) -> bytes:
        if seq is None:
            seq = self.seq.get(id(ep), 0)
            self.seq[id(ep)] = seq + 1
        return ep.encode(rp.Sample(step, 0.15, 1.0, 2.0, rp.NO_STEP, 0, seq))


def deliver(ep: rs.Endpoint, data: bytes, now: int = 0) -> str:
    try:
        return ep.receive(ep.decode(data), now)
    except rp.ProtocolError as e:
        return type(e).__name__


def shake(h: rs.Endpoint, r: rs.Endpoint, w: Wire) -> list[str]:
    """Both start: each HELLO answered while `reply_due`, until both are bound."""
    out = [deliver(r, w.hello(h)), deliver(h, w.hello(r))]
    while r.reply_due or h.reply_due:
        if r.reply_due:
            out.append(deliver(h, w.hello(r)))
        if h.reply_due:
            out.append(deliver(r, w.hello(h)))
    return out


def test_the_handshake_binds_both_sides_to_one_session_key() -> None:
    h, r, w = host(), rig(), Wire()
    verdicts = shake(h, r, w)
    assert verdicts[:2] == [rs.UNBOUND_HELLO, rs.BOUND]  # the host heard the rig's echo
    assert h.bound and r.bound and (h.peer, r.peer) == (RIG, HOST)
    assert deliver(h, w.sample(r, 1)) == rs.ACCEPTED
    cmd = r.encode(rp.Command(1, 2.0))  # a rig cannot send what only hosts send
    assert deliver(h, cmd) == rs.UNEXPECTED_TYPE


def test_a_recorded_hello_binds_nothing_in_a_new_run() -> None:
    """Issue 12: a HELLO recorded from an earlier session reset the sequence filter and
    an old sample was accepted. A new host run has a new nonce: the recorded HELLO
    echoes the old one, and the recorded sample is not tagged for any session it has."""
    h, r, w = host(), rig(), Wire()
    shake(h, r, w)
    recorded_hello = w.hello(r)
    recorded_sample = w.sample(r, 7)
    h2 = host(0x3333)  # the host restarts
    assert deliver(h2, recorded_hello) == rs.UNBOUND_HELLO and not h2.bound
    assert deliver(h2, recorded_sample) == "NoSession"
    shake(h2, r, w)  # the real rig shakes hands with the new run
    assert deliver(h2, recorded_hello) == rs.UNBOUND_HELLO  # echoes 0x2222, not 0x3333
    assert deliver(h2, recorded_sample) == "BadTag"
    assert deliver(h2, w.sample(r, 8)) == rs.ACCEPTED


def test_an_old_session_of_this_run_cannot_come_back() -> None:
    """The rig restarts; a HELLO recorded in its first session (echoing this host's
    nonce, so bound-looking) must not switch the host back to that session, or that
    session's recorded samples would authenticate again."""
    h, r1, w = host(), rig(), Wire()
    shake(h, r1, w)
    recorded_hello, recorded_sample = w.hello(r1), w.sample(r1, 5)
    r2 = rig(0x4444)
    shake(h, r2, w)
    assert h.peer == 0x4444 and h.sessions == 2
    assert deliver(h, recorded_hello) == rs.OLD_SESSION
    assert deliver(h, recorded_sample) == "BadTag" and h.peer == 0x4444


def test_a_withheld_hello_of_a_dead_host_run_cannot_rebind_the_rig() -> None:
    """Issue 22: an on-path attacker withholds the HELLO with which a host run answers
    the rig (it echoes the rig's nonce); that run dies, the next one binds. Replayed
    later, the withheld HELLO bound the rig to the dead run ("host restarted"), filed
    the live one as a past session and the rig refused it from then on. A binding HELLO
    must now echo the challenge the rig drew after its last bind: that one does not."""
    r, w = rig(), Wire()
    dead = host(0x3333)
    deliver(r, w.hello(dead))  # the first host run announces itself
    assert deliver(dead, w.hello(r)) == rs.BOUND  # it binds on the rig's answer
    withheld = w.hello(dead)  # its answer, echoing the rig, never reaches the rig
    live = host()  # the next host run
    shake(live, r, w)
    assert r.peer == HOST and r.sessions == 1
    assert deliver(r, withheld) == rs.OLD_SESSION
    assert r.peer == HOST and r.sessions == 1 and not r.past
    assert deliver(live, w.sample(r, 1)) == rs.ACCEPTED  # the live session goes on
    # The rig echoes what it heard last, the dead run, until the live run's next HELLO:
    # the live host drops that one HELLO and keeps its session.
    assert deliver(live, w.hello(r)) == rs.UNBOUND_HELLO and live.peer == RIG
    assert deliver(r, w.hello(live)) == rs.ACCEPTED and r.heard == HOST
    assert deliver(live, w.hello(r)) == rs.ACCEPTED


def test_a_withheld_hello_of_a_dead_rig_run_cannot_rebind_the_host() -> None:
    """The same attack on the host (session.py is both ends): a rig run's answer is
    withheld, the rig reboots and binds again; the replayed answer binds nothing."""
    h, w = host(), Wire()
    dead = rig(0x4444)
    deliver(h, w.hello(dead))
    assert deliver(dead, w.hello(h)) == rs.BOUND
    withheld = w.hello(dead)
    live = rig()
    shake(h, live, w)
    assert h.peer == RIG and h.sessions == 1
    assert deliver(h, withheld) == rs.OLD_SESSION
    assert h.peer == RIG and h.sessions == 1
    assert deliver(h, w.sample(live, 1)) == rs.ACCEPTED


def test_a_session_bound_to_a_dead_run_lasts_until_the_live_one_answers() -> None:
    """What the challenge cannot stop: a withheld HELLO delivered before any other bind
    echoes the current challenge and binds (it was made after the rig's last bind). The
    live host, whose own answer was withheld too, hears the rig's new challenge, answers
    it and takes the session back at once; its withheld answer, released late, is old."""
    r, w = rig(), Wire()
    dead, live = host(0x3333), host()
    deliver(r, w.hello(dead))
    deliver(dead, w.hello(r))
    withheld_dead = w.hello(dead)
    deliver(r, w.hello(live))
    assert deliver(live, w.hello(r)) == rs.BOUND
    withheld_live = w.hello(live)
    assert deliver(r, withheld_dead) == rs.BOUND and r.peer == 0x3333
    assert deliver(r, withheld_live) == rs.OLD_SESSION  # echoes the retired challenge
    assert deliver(live, w.hello(r)) == rs.ACCEPTED  # the rig's HELLO: a new challenge
    assert live.reply_due  # answered at once
    assert deliver(r, w.hello(live)) == rs.BOUND and r.peer == HOST and r.sessions == 2
    assert deliver(live, w.sample(r, 1)) == rs.ACCEPTED


def test_a_replayed_in_session_hello_is_a_duplicate_and_unbound_ones_change_nothing() -> None:
    h, r, w = host(), rig(), Wire()
    shake(h, r, w)
    hello = w.hello(r)
    assert deliver(h, hello) == rs.ACCEPTED and deliver(h, hello) == rs.DUPLICATE
    stranger = rig(0x5555)  # a second rig (or a recording) announcing itself
    assert deliver(h, w.hello(stranger)) == rs.UNBOUND_HELLO
    assert h.reply_due and h.heard == 0x5555 and h.peer == RIG  # echoed, not bound
    assert deliver(h, w.sample(r, 2)) == rs.ACCEPTED


def test_memory_of_past_sessions_is_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rs, "MAX_PAST_SESSIONS", 3)
    h, w = host(), Wire()
    for n in range(4):
        shake(h, rig(0x100 + n), w)
    assert h.bound and len(h.past) == 3
    first = h.nonce
    r = rig(0x200)
    deliver(r, w.hello(h))
    assert deliver(h, w.hello(r)) == rs.UNBOUND_HELLO  # full: a fresh nonce, a fresh start
    assert h.nonce != first and not h.bound and not h.past
    shake(h, r, w)
    assert h.bound and h.peer == 0x200


# -- the fuzz --------------------------------------------------------------------------------
KINDS = (
    "genuine",
    "replay",
    "reorder",
    "truncate",
    "flip",
    "forged",
    "wrong_session",
    "far_future",
    "random",
    "tail",
)
WEIGHTS = (40, 10, 8, 8, 8, 8, 5, 5, 4, 4)
CUM_WEIGHTS = tuple(sum(WEIGHTS[: i + 1]) for i in range(len(WEIGHTS)))


def test_stream_fuzz_100k_nothing_without_the_key_is_accepted() -> None:
    """110,000 datagrams at a host endpoint from a rig that restarts 5 times, mixed with
    forged (another key), replayed (any earlier datagram, HELLOs of every session
    included), reordered, truncated, altered, wrong-session, far-future (a key
    holder's seq + 2^30), random and overlong datagrams. Every verdict is counted; an
    accepted datagram is always a genuine one of the current session, accepted once,
    in sequence order; nothing else ever is."""
    rng = random.Random(20261216)
    h, w = host(), Wire()
    r = rig(rng.getrandbits(64) | 1)
    shake(h, r, w)
    hellos = [w.hello(r)]  # one HELLO per rig session, recorded for replay
    forger = rs.Endpoint(OTHER_KEYS, rp.ROLE_RIG, (rp.Command,), RATE, 1)
    wrong = KEYS.session(r.nonce ^ 1, h.nonce)
    counts: Counter[str] = Counter()
    sent_by_kind: Counter[str] = Counter()
    genuine: set[bytes] = set()  # what the rig made in the current session (sent or not)
    accepted: set[bytes] = set()
    recorded: list[bytes] = []  # everything the rig ever sent, every session
    held: bytes | None = None
    last_seq = -1
    step = 0
    now = 0
    total = 110_000
    start = time.perf_counter()
    for i in range(total):
        now += 125_000  # 8000 datagrams/s, the endpoint's own rate
        if i and i % 20_000 == 0:  # the rig reboots: new nonce, seq from 0
            r = rig(rng.getrandbits(64) | 1)
            w.seq.pop(id(r), None)
            shake(h, r, w)
            hellos.append(w.hello(r))
            recorded.extend(hellos)
            genuine.clear()
            last_seq = -1
            wrong = KEYS.session(r.nonce ^ 1, h.nonce)
        kind = rng.choices(KINDS, cum_weights=CUM_WEIGHTS)[0]
        step += 1
        fresh = w.sample(r, step)
        recorded.append(fresh)
        genuine.add(fresh)
        data: bytes
        if kind == "genuine":
            data = fresh
        elif kind == "replay":
            data = recorded[rng.randrange(max(1, len(recorded) - 1))]
        elif kind == "reorder":
            if held is None:
                held = fresh
                continue
            data, held = held, None
        elif kind == "truncate":
            data = fresh[: rng.randrange(len(fresh))]
        elif kind == "flip":
            buf = bytearray(fresh)
            buf[rng.randrange(len(buf))] ^= rng.randint(1, 255)
            data = bytes(buf)
        elif kind == "forged":  # the same nonces, another key
            if forger.nonce != r.nonce:
                forger = rs.Endpoint(OTHER_KEYS, rp.ROLE_RIG, (rp.Command,), RATE, r.nonce)
                forger.receive(
                    rp.Hello(
                        h.nonce,
                        r.nonce,
                        rp.ROLE_HOST,
                        0,
                        500_000,
                        1,
                        1.0,
                        0.0,
                        0.0,
                        0.0,
                        1,
                        forger.challenge,
                    ),
                    0,
                )
            data = (
                forger.encode(rp.Sample(step, 0.1, 0.0, 0.0, 0, 0, i))
                if i % 2
                else forger.encode(forger.hello(0, 500_000, 1, 110.0, 50.0, 0.0, 0.3))
            )
        elif kind == "wrong_session":  # the right key, a session that is not this one
            data = rp.encode(rp.Sample(step, 0.1, 0.0, 0.0, 0, 0, i), KEYS, wrong)
        elif kind == "far_future":
            data = w.sample(r, step, seq=(w.seq[id(r)] + 2**30) & rp.U32)
        elif kind == "random":
            data = rng.randbytes(rng.randrange(120))
        else:
            data = fresh + rng.randbytes(rng.randint(1, 64))
        sent_by_kind[kind] += 1
        try:
            msg = h.decode(data)
            verdict = h.receive(msg, now)
        except rp.ProtocolError as e:
            verdict = type(e).__name__
        counts[verdict] += 1
        if verdict in (rs.ACCEPTED, rs.BOUND):
            assert data in genuine and data not in accepted, (kind, verdict)
            assert isinstance(msg, rp.Sample) and msg.seq > last_seq
            accepted.add(data)
            last_seq = msg.seq
    wall = time.perf_counter() - start
    n = sum(counts.values())
    print(
        f"stream fuzz: {n} datagrams in {wall:.2f} s, verdicts {dict(counts)}, "
        f"sent {dict(sent_by_kind)}"
    )
    assert n == sum(sent_by_kind.values()) >= 100_000
    assert counts[rs.ACCEPTED] == len(accepted)
    # Forged, truncated, altered, wrong-session and random datagrams never pass the tag
    # or the length checks; a key holder's far-future one is out of window.
    assert counts[rs.OUT_OF_WINDOW] == sent_by_kind["far_future"]
    assert counts["BadTag"] >= sent_by_kind["forged"] + sent_by_kind["wrong_session"]
    # Accepted: genuine ones, released reordered ones and replays of genuine ones that
    # had not arrived yet (a late first copy), never more.
    assert counts[rs.ACCEPTED] <= (
        sent_by_kind["genuine"] + sent_by_kind["reorder"] + sent_by_kind["replay"]
    )
    assert counts[rs.ACCEPTED] >= 0.9 * sent_by_kind["genuine"]
    assert h.sessions == 6 and counts[rs.OLD_SESSION] > 0  # replayed HELLOs of old sessions
    for verdict in (rs.DUPLICATE, rs.OUT_OF_ORDER, "Truncated", "Oversized", "BadMagic"):
        assert counts[verdict] > 0, verdict
