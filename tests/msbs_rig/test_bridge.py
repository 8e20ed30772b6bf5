"""hardware_bridge on its own: against the rig emulator (each injected fault) or a fake rig
(commands and u_max, e-stop and re-arm, the coil guard and its writers, start-up
parameters and the key file, shutdown on a signal, a live fuzz of its UDP port, a second
position publisher).

Everything runs in-process on the conftest's private ROS domain: the emulator in a thread
or the fake rig's socket, the bridge (with its reader thread) on one EventsExecutor spun by
the test; plain nodes stand in for the controller. Only the signal test starts the node as
a process. The bridge with the estimator and controller is tests/graph/test_bridge_loop.py.
"""

from __future__ import annotations

import math
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from bridge_harness import (
    ENV,
    Listener,
    add_node_fixture,  # noqa: F401 - the fixtures add_node, executor, listen, spin_until
    executor_fixture,  # noqa: F401
    listen_fixture,  # noqa: F401
    params_for,
    rig,
    spin_until_fixture,  # noqa: F401
)
from hypothesis import given, settings
from rclpy.parameter import Parameter
from rig_doubles import KEY, KEYS, FakeRig, Mutations, ReferenceModel, mutants, mutations
from trigger_call import call_trigger

from msbs.loop.simulator import settings as sim_settings
from msbs.params import ParamError
from msbs.runtime.coil_guard import writer_identity
from msbs.topics import COMMAND, CURRENT, POSITION, STATE
from msbs_graph.parameters import overrides
from msbs_graph.safety import SAFETY, safety_qos
from msbs_interfaces.msg import CoilCommand, PositionMeasurement, SafetyState
from msbs_rig import protocol as rp
from msbs_rig.bridge_node import BridgeNode
from msbs_rig.faults import FaultConfig
from msbs_rig.link import DROP_REASONS, LinkState

DECODE_REASONS = (
    "truncated",
    "oversized",
    "bad_magic",
    "bad_version",
    "bad_type",
    "no_session",
    "bad_tag",
    "bad_value",
)
KEY_FILE = ""  # set by the key_file fixture: KEY as an operator keeps it


@pytest.fixture(autouse=True, scope="module")
def key_file(tmp_path_factory: pytest.TempPathFactory) -> str:
    global KEY_FILE
    path = tmp_path_factory.mktemp("key") / "rig.key"
    path.write_text(KEY.hex() + "\n")
    path.chmod(0o600)
    KEY_FILE = str(path)
    return KEY_FILE


def steps_of(items: list[tuple[int, float, bool]]) -> list[int]:
    return [k for k, _, _ in items]


# -- faults ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kind", ["duplicate", "reorder", "corrupt", "truncate", "oversize", "drop"]
)
def test_each_injected_fault_is_counted_and_never_published(
    kind: str,
    add_node: Callable[..., Any],
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Real-time rig (500 Hz, so the in-process listener keeps up) with one fault at
    p = 0.2 on what it sends. Whatever the bridge publishes is exactly what the rig
    measured, once, in order; what the fault altered is counted by its reason."""
    period = 0.002
    values = {**sim_settings("paper-sim", "none", "pid"), "control_period": period}
    faults = FaultConfig(**{kind: 0.2}, seed=3)
    emu, _ = rig(values, mode="realtime", faults=faults)
    bridge = add_node(
        BridgeNode,
        key_file=KEY_FILE,
        **params_for(BridgeNode, values, bind_port=0, rig_port=emu.address[1], sample_timeout=2.0),
    )
    emu.set_host(*bridge.link.address)
    seen = listen(POSITION)
    assert spin_until(lambda: bridge.position_out.pub.get_subscription_count() >= 1, 5.0)
    t = threading.Thread(target=emu.run, kwargs={"duration": 0.5}, daemon=True)
    t.start()
    try:
        assert spin_until(lambda: not t.is_alive(), 30.0)
        c = bridge.link.counters
        sent = emu.counters.datagrams_sent
        assert spin_until(
            lambda: c.received == sent and len(seen.position) == bridge.forwarded, 5.0
        ), (c, sent)
    finally:
        emu.stop()
        t.join(5)
        emu.close()
    inj = emu.tx_faults
    assert c.consistent() and c.wrong_source == 0 and inj.faulted > 10
    assert bridge.forwarded == c.samples and bridge.markers == 0 and bridge.loop_errors == 0
    steps = steps_of(seen.position)
    assert steps == sorted(set(steps))  # once each, in order
    ys = emu.ccd.ys  # type: ignore[attr-defined]
    assert all(y == ys[k] and ok for k, y, ok in seen.position)  # unaltered
    others = {r: getattr(c, r) for r in DROP_REASONS}
    if kind == "duplicate":
        assert others.pop("duplicate") == inj.faulted
    elif kind == "reorder":
        assert others.pop("out_of_order") == inj.faulted - inj.flushed > 0
    elif kind == "corrupt":
        # Two of the 1-3 flips can hit one byte and cancel (~1e-4 per datagram): such a
        # datagram is intact and rightly accepted.
        assert 0 <= inj.faulted - sum(others.pop(r) for r in DECODE_REASONS) <= 1
    elif kind in ("truncate", "oversize"):
        assert others.pop(kind + "d") == inj.faulted
    else:  # dropped datagrams never arrive: gaps in the steps, nothing counted
        missing = steps[-1] - steps[0] + 1 - len(steps)
        assert 0 < missing <= inj.faulted
    assert not any(others.values()), others
    print(
        f"{kind}: rig sent {sent} datagrams, {inj.faulted} faulted; bridge "
        f"published {len(steps)} samples; counters "
        + " ".join(f"{r}={getattr(c, r)}" for r in DROP_REASONS if getattr(c, r))
    )


# -- commands, parameters, shutdown ---------------------------------------------------------
def commands_for(r: FakeRig, seconds: float) -> list[rp.Command]:
    """The COMMANDs that reach the fake rig within `seconds` (a stale bridge never stops)."""
    out: list[rp.Command] = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0 and select.select([r.sock], [], [], left)[0]:
        msg = r.ep.decode(r.sock.recv(2048))
        if isinstance(msg, rp.Command):
            out.append(msg)
    return out


@pytest.fixture
def fake_rig() -> Iterator[FakeRig]:
    r = FakeRig()
    yield r
    r.sock.close()


def shake_hands(r: FakeRig, bridge: BridgeNode, spin_until: Callable[..., bool]) -> None:
    """The fake rig's handshake with the bridge: bound on both sides afterwards."""
    r.host = bridge.link.address
    r.handshake(bridge.link.nonce, bridge.link.endpoint.challenge)
    assert spin_until(lambda: bridge.link.bound, 5.0)


def test_commands_never_exceed_u_max_and_bad_ones_go_out_as_zero(
    add_node: Callable[..., Any], fake_rig: FakeRig, spin_until: Callable[..., bool]
) -> None:
    bridge = add_node(
        BridgeNode, key_file=KEY_FILE, bind_port=0, rig_port=fake_rig.port, sample_timeout=10.0
    )
    shake_hands(fake_rig, bridge, spin_until)
    pub = add_node("controller").create_publisher(CoilCommand, COMMAND, 10)
    assert spin_until(lambda: pub.get_subscription_count() >= 1, 5.0)
    fake_rig.sample(7)
    assert spin_until(lambda: bridge.link.state is LinkState.OK, 5.0)
    me = writer_identity("/controller")

    def sent(voltage: float, step: int = 7) -> rp.Command:
        """The one COMMAND that reaches the rig for a CoilCommand."""
        pub.publish(command(me, step, voltage))
        got: list[rp.Command] = []
        assert spin_until(lambda: bool(got.extend(commands_for(fake_rig, 0.01)) or got), 5.0)
        assert len(got) == 1, got
        return got[0]

    assert sent(50.0).voltage == 50.0
    assert sent(1e9).voltage == 110.0 and sent(-1e9).voltage == -110.0
    c = sent(math.nan)
    assert c.voltage == 0.0 and not c.flags & rp.CMD_ENABLE
    c = sent(5.0, step=2**64 - 1)  # not a step: 0 V for the last one, counted
    assert (c.step, c.voltage) == (7, 0.0) and bridge.bad_commands == 1

    # u_max can be lowered at run time; a value outside its range is refused with why.
    ok = bridge.set_parameters([Parameter("u_max", value=20.0)])[0]
    assert ok.successful and sent(100.0).voltage == 20.0
    bad = bridge.set_parameters([Parameter("u_max", value=5000.0)])[0]
    assert not bad.successful and "u_max out of range" in bad.reason
    fixed = bridge.set_parameters([Parameter("rig_port", value=1234)])[0]
    assert not fixed.successful
    assert sent(-100.0).voltage == -20.0
    c = bridge.link.counters
    assert (c.commands_clamped, c.commands_nonfinite) == (4, 1)

    # The rig's HELLO can only lower the limit; a nonsense one (u_max <= 0, which silenced
    # the coil before) is refused by value, even from a key holder.
    bridge.set_parameters([Parameter("u_max", value=110.0)])
    fake_rig.hello(u_max=30.0)
    assert spin_until(lambda: bridge.link.u_max == 30.0, 5.0)
    assert sent(100.0).voltage == 30.0
    hello = fake_rig.encode(fake_rig.ep.hello(0, 500_000, 1000, 30.0, 50.0, 0.0, 0.312))
    for u in (0.0, -50.0):
        fake_rig.send_raw(rp.seal(hello[:46] + struct.pack("<d", u) + hello[54:-16], KEYS))
    assert spin_until(lambda: bridge.link.counters.bad_value == 2, 5.0)
    assert bridge.link.u_max == 30.0 and sent(10.0).voltage == 10.0


def test_rearm_is_refused_while_an_input_is_invalid(
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Refused, naming why, while no controller answers, while the rig reports its own
    e-stop, while the link is stale; meanwhile each sample is answered with ESTOP."""
    bridge = add_node(
        BridgeNode, key_file=KEY_FILE, bind_port=0, rig_port=fake_rig.port, sample_timeout=0.3
    )
    shake_hands(fake_rig, bridge, spin_until)
    seen = listen()
    fake_rig.sample(1)
    assert spin_until(lambda: bridge.link.state is LinkState.OK, 5.0)
    assert seen.call(spin_until, "/plant/estop").success
    r = seen.call(spin_until, "/plant/rearm")
    assert not r.success and "no controller has sent a command yet" in r.message
    for k in range(2, 6):
        fake_rig.sample(k, status=rp.ST_ESTOP | rp.ST_LOCAL_ESTOP)
    cmds: list[rp.Command] = []
    assert spin_until(
        lambda: (
            bool(cmds.extend(commands_for(fake_rig, 0.01)))
            or {c.step for c in cmds} >= {2, 3, 4, 5}
        ),
        5.0,
    )
    assert all(c.flags == rp.CMD_ESTOP and c.voltage == 0.0 for c in cmds)
    r = seen.call(spin_until, "/plant/rearm")
    assert not r.success and "its own e-stop (local_estop)" in r.message
    assert spin_until(lambda: bridge.link.state is LinkState.STALE, 5.0)
    r = seen.call(spin_until, "/plant/rearm")
    assert not r.success and "link stale" in r.message
    assert bridge.link.estopped and bridge.link.counters.rig_estops == 0  # host asked first


# -- the coil guard: who drives the coil, the late and the silent controller ---------------
def command(writer: str, step: int, voltage: float, status: int = 0) -> CoilCommand:
    """A CoilCommand as a controller sends it: its writer identity in header.frame_id."""
    msg = CoilCommand(sample_index=step, voltage=voltage, status=status)
    msg.header.frame_id = writer
    return msg


def gather(out: list[rp.Command], r: FakeRig, seconds: float) -> list[rp.Command]:
    """`out` with the COMMANDs that reach the fake rig within `seconds` appended."""
    out.extend(commands_for(r, seconds))
    return out


def next_commands(
    r: FakeRig, spin_until: Callable[..., bool], n: int, timeout: float = 5.0
) -> list[rp.Command]:
    """The next `n` COMMANDs that reach the fake rig (HELLOs skipped), spinning the
    executor meanwhile (the bridge takes commands there); exactly `n` within `timeout`."""
    out: list[rp.Command] = []
    spin_until(lambda: len(gather(out, r, 0.002)) >= n, timeout)
    assert len(out) == n, out
    return out


def rig_bridge(
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    spin_until: Callable[..., bool],
    **params: object,
) -> BridgeNode:
    """A real-time bridge bound to the fake rig, which has sent sample 7."""
    bridge = add_node(
        BridgeNode,
        key_file=KEY_FILE,
        bind_port=0,
        rig_port=fake_rig.port,
        sample_timeout=10.0,
        **params,
    )
    shake_hands(fake_rig, bridge, spin_until)
    fake_rig.sample(7)
    assert spin_until(lambda: bridge.link.state is LinkState.OK and bridge.forwarded == 1, 5.0)
    return bridge


def test_a_second_writer_is_refused_and_never_reaches_the_rig_estopped_or_not(
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Without DDS Security anyone on the domain can publish the command topic. Only the
    bound controller's commands reach the rig: a second controller (its own identity), a
    writer with no identity and one of another node are refused, counted and named, e-
    stopped or not, and none of them latches anything (a stray writer must not drop the
    model). Discovery's view (who publishes the topic) is an ERROR naming the node.
    Before, any other publisher latched the e-stop, and a second /controller got through."""
    bridge = rig_bridge(add_node, fake_rig, spin_until, command_hold=1.0)
    seen = listen()
    ctl = add_node("controller").create_publisher(CoilCommand, COMMAND, 10)
    stray = add_node("intruder").create_publisher(CoilCommand, COMMAND, 10)
    assert spin_until(
        lambda: ctl.get_subscription_count() >= 1 and stray.get_subscription_count() >= 1, 5.0
    )
    me, second = writer_identity("/controller"), writer_identity("/controller")
    rogues = [
        (ctl, second),  # a second controller: the right name, another identity
        (stray, ""),  # `ros2 topic pub`: no identity
        (stray, writer_identity("/intruder")),  # an identity of another node
    ]
    cmds: list[rp.Command] = []

    def round_of_commands(step: int) -> None:
        """The bound controller, then every rogue (80 V), each one taken by the bridge;
        what reached the rig meanwhile. Each round refreshes the bound controller, so no
        rogue rebinds within command_hold."""
        g = bridge.guard
        refused, rx = g.refused_commands, g.bound_rx_ns
        ctl.publish(command(me, step, 5.0))
        for pub, writer in rogues:
            pub.publish(command(writer, step, 80.0))
        assert spin_until(lambda: g.refused_commands == refused + 3 and g.bound_rx_ns > rx, 5.0), (
            g.refused_by,
            refused,
        )
        cmds.extend(commands_for(fake_rig, 0.01))

    for _ in range(3):
        round_of_commands(7)
    g = bridge.guard
    assert g.bound == me and g.rebinds == 0
    assert set(g.refused_by) == {second, "<no identity>", rogues[2][1]}
    assert cmds and all((c.step, c.voltage) == (7, 5.0) for c in cmds)  # never 80 V
    assert not bridge.link.estopped and bridge.link.counters.estops == 0
    assert spin_until(
        lambda: (
            seen.diag()
            .get("command_publishers", "")
            .startswith("unexpected publisher(s) on the command topic: /intruder")
        ),
        5.0,
    )
    level, message, diag = seen.diagnostics[-1]
    assert level == 2 and "/intruder" in message
    assert diag["estopped"] == "false" and int(diag["refused_commands"]) >= 9
    assert second in diag["refused_writers"] and diag["bound_writer"] == me

    # E-stopped: still refused, and the rig gets 0 V with ESTOP only.
    assert call_trigger(
        seen.node, spin_until, "/plant/estop", lambda: ctl.publish(command(me, 7, 5.0))
    )
    # What went out before: the last one is the e-stop's own (0 V, ESTOP, at once).
    assert spin_until(
        lambda: bool(gather(cmds, fake_rig, 0.01)) and cmds[-1].flags == rp.CMD_ESTOP, 5.0
    )
    cmds.clear()
    for _ in range(3):
        round_of_commands(7)
    fake_rig.sample(8)  # answered by the bridge: 0 V, ESTOP
    cmds += next_commands(fake_rig, spin_until, 1)
    assert all(c.voltage == 0.0 and c.flags == rp.CMD_ESTOP for c in cmds), cmds
    assert bridge.link.estop_reason == "~/estop service" and g.held_commands > 0
    # The stray writer does not block the re-arm: the bound controller answers.
    r = call_trigger(
        seen.node, spin_until, "/plant/rearm", lambda: ctl.publish(command(me, 7, 5.0))
    )
    assert r.success, r.message
    assert g.bound == me


def test_a_writer_dds_lists_without_its_name_latches_nothing_and_is_named_later(
    monkeypatch: pytest.MonkeyPatch,
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Discovery lists a writer under DDS's placeholder until its participant says its
    node's name (about 2 of 20 bridge start-ups latched a false e-stop from it). The
    placeholder is not foreign: nothing latches, the bound controller's commands pass,
    and the check looks again (the count is not cached) until the name is known."""
    bridge = rig_bridge(add_node, fake_rig, spin_until)
    seen = listen()
    placeholder = SimpleNamespace(
        node_namespace="_NODE_NAMESPACE_UNKNOWN_", node_name="_NODE_NAME_UNKNOWN_"
    )
    listing: list[Any] = [placeholder]  # what discovery says of the one writer (ctl)
    real = bridge.get_publishers_info_by_topic
    looks = [0]  # the bridge's looks at the command topic's publishers

    def discovery(topic: str, no_mangle: bool = False) -> list[Any]:
        if topic != COMMAND:
            return real(topic, no_mangle)
        looks[0] += 1
        return listing

    monkeypatch.setattr(bridge, "get_publishers_info_by_topic", discovery)
    ctl = add_node("controller").create_publisher(CoilCommand, COMMAND, 10)
    assert spin_until(lambda: ctl.get_subscription_count() >= 1, 5.0)
    me = writer_identity("/controller")
    for step in (7, 8):  # two looks at the graph (the 1 Hz report), a command after each
        if step == 8:
            fake_rig.sample(8)
            assert spin_until(lambda: bridge.forwarded == 2, 5.0)
        n = looks[0]  # the 1 Hz report looks again: the count was not cached
        assert spin_until(lambda n=n: looks[0] > n, 5.0)
        assert seen.diag().get("command_publishers", "ok") == "ok"
        ctl.publish(command(me, step, 5.0))
        (got,) = next_commands(fake_rig, spin_until, 1)
        assert (got.step, got.voltage, got.flags) == (step, 5.0, rp.CMD_ENABLE)
    assert not bridge.link.estopped and seen.diag().get("estopped") == "false"
    # The writer's name arrives (here: someone else's): the next look names it.
    listing[:] = [SimpleNamespace(node_namespace="/", node_name="intruder")]
    assert spin_until(
        lambda: (
            seen.diag().get("command_publishers")
            == "unexpected publisher(s) on the command topic: /intruder"
        ),
        5.0,
    )
    assert not bridge.link.estopped and bridge.link.counters.estops == 0


def test_a_late_controller_is_held_and_a_silent_one_ramps_and_latches(
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """Real time: when rig sample k arrives and the controller has not answered the
    sample before it, the bridge answers: the last command again, for its own step,
    while it is at most command_hold old (degraded); then the ramp to 0 V over
    safe_ramp, a new value each sample; then the latch (0 V and ESTOP, /msbs/safety,
    ~/rearm). The rig's 2-period watchdog never fires while the bridge is alive: it
    gets a command every sample. Here command_hold is 10 periods and safe_ramp 4, and
    the fake rig's steps jump to reach them with few samples."""
    bridge = rig_bridge(add_node, fake_rig, spin_until, command_hold=0.005, safe_ramp=0.002)
    seen = listen()
    safety: list[SafetyState] = []
    seen.node.create_subscription(SafetyState, SAFETY, safety.append, safety_qos())
    ctl = add_node("controller").create_publisher(CoilCommand, COMMAND, 10)
    assert spin_until(lambda: ctl.get_subscription_count() >= 1, 5.0)
    me = writer_identity("/controller")
    ctl.publish(command(me, 7, 8.0))
    (got,) = next_commands(fake_rig, spin_until, 1)
    assert (got.step, got.voltage) == (7, 8.0)
    g = bridge.guard
    n = bridge.forwarded

    def sample(step: int) -> None:
        """Rig sample `step`, once a period has passed since the bridge last sent (the
        bridge resends a held command only then: the rig still holds a newer one)."""
        nonlocal n
        assert spin_until(lambda: time.monotonic_ns() - bridge._sent_ns >= bridge.period_ns, 5.0)
        fake_rig.sample(step)
        n += 1
        assert spin_until(lambda: bridge.forwarded == n, 5.0)

    sample(8)  # answered 7: on time, nothing from the bridge
    assert commands_for(fake_rig, 0.05) == [] and g.degraded_steps == 0
    # Late: 8 is not answered when 9 arrives. Held within command_hold (10 periods).
    held = []
    for step in (9, 17, 18):
        sample(step)
        held += next_commands(fake_rig, spin_until, 1)
    assert [(c.step, c.voltage, c.flags) for c in held] == [(7, 8.0, rp.CMD_ENABLE)] * 3
    assert g.degraded_steps == 3 and g.watchdog_trips == 0 and bridge.bridge_answers == 3
    assert spin_until(lambda: seen.diag().get("degraded_steps") == "3", 5.0)
    assert seen.diagnostics[-1][0] == 0  # degraded is OK: the loop still runs
    # Silent past the hold (sample 18 answered 17: 10 periods after 7): the ramp.
    ramp = []
    for step in (19, 20, 21, 22):
        sample(step)
        ramp += next_commands(fake_rig, spin_until, 1)
    assert [c.step for c in ramp] == [7] * 4 and all(c.flags == rp.CMD_ENABLE for c in ramp)
    assert [c.voltage for c in ramp] == pytest.approx([6.4, 4.8, 3.2, 1.6])
    assert g.watchdog_trips == 1 and not bridge.link.estopped
    # The controller comes back during the ramp: held, not forwarded (the ramp goes on).
    ctl.publish(command(me, 22, 30.0))
    assert spin_until(lambda: g.held_commands == 1, 5.0)
    # The ramp ends: the latch, 0 V with ESTOP at once, published, kept.
    sample(23)
    (latch,) = next_commands(fake_rig, spin_until, 1)
    assert (latch.step, latch.voltage, latch.flags) == (23, 0.0, rp.CMD_ESTOP)
    assert bridge.link.estopped and bridge.link.estop_reason.startswith("command watchdog")
    assert spin_until(lambda: bool(safety) and safety[-1].estopped, 5.0)
    assert safety[-1].reason.startswith("command watchdog")
    sample(24)  # latched: each sample answered with ESTOP, whatever the controller says
    ctl.publish(command(me, 24, 30.0))
    assert spin_until(lambda: g.held_commands == 2, 5.0)
    cmds = commands_for(fake_rig, 0.05)
    assert cmds and all(c.voltage == 0.0 and c.flags == rp.CMD_ESTOP for c in cmds)
    assert g.safe_steps >= 4 + 2 and bridge.link.counters.estops == 1
    assert spin_until(lambda: seen.diag().get("watchdog_trips") == "1", 5.0)
    # Re-armed at the bridge only, with the controller answering: commands pass again.
    r = call_trigger(
        seen.node, spin_until, "/plant/rearm", lambda: ctl.publish(command(me, 24, 2.0))
    )
    assert r.success, r.message
    ctl.publish(command(me, 24, 2.0))
    (back,) = next_commands(fake_rig, spin_until, 1)
    assert (back.voltage, back.flags) == (2.0, rp.CMD_ENABLE | rp.CMD_REARM)


def test_a_respawned_controller_binds_only_after_silence_and_keeps_the_latch(
    add_node: Callable[..., Any],
    fake_rig: FakeRig,
    listen: Callable[..., Listener],
    spin_until: Callable[..., bool],
) -> None:
    """A controller that restarts has a new identity: refused while the bound one still
    speaks (within command_hold), bound once that one has been silent for command_hold;
    a latch set before stays set (its commands go out as 0 V with ESTOP) until
    /plant/rearm."""
    hold = 0.3
    bridge = rig_bridge(add_node, fake_rig, spin_until, command_hold=hold)
    seen = listen()
    ctl = add_node("controller").create_publisher(CoilCommand, COMMAND, 10)
    assert spin_until(lambda: ctl.get_subscription_count() >= 1, 5.0)
    old, new = writer_identity("/controller"), writer_identity("/controller")
    ctl.publish(command(old, 7, 5.0))
    assert next_commands(fake_rig, spin_until, 1)[0].voltage == 5.0
    assert call_trigger(
        seen.node, spin_until, "/plant/estop", lambda: ctl.publish(command(old, 7, 5.0))
    )
    g = bridge.guard
    cmds: list[rp.Command] = []
    # What went out before: the last one is the e-stop's own (0 V, ESTOP, at once).
    assert spin_until(
        lambda: bool(gather(cmds, fake_rig, 0.01)) and cmds[-1].flags == rp.CMD_ESTOP, 5.0
    )
    cmds.clear()

    def both() -> bool:
        ctl.publish(command(old, 7, 5.0))
        ctl.publish(command(new, 7, 60.0))
        cmds.extend(commands_for(fake_rig, 0.01))
        return g.refused_by.get(new, 0) >= 3

    assert spin_until(both, 10.0)
    assert g.bound == old and g.rebinds == 0
    # The old one stops: the new one binds once it has been silent for command_hold.
    old_rx = g.bound_rx_ns

    def new_only() -> bool:
        nonlocal old_rx
        if g.bound == old:
            old_rx = g.bound_rx_ns  # its last command, as the bridge took it
        ctl.publish(command(new, 7, 60.0))
        cmds.extend(commands_for(fake_rig, 0.01))
        return g.bound == new

    assert spin_until(new_only, 10.0)
    assert g.bound_rx_ns - old_rx >= hold * 1e9 and g.rebinds == 1
    assert g.refused_by[new] >= 3  # every one before the silence
    fake_rig.sample(8)  # answered by the bridge: 0 V, ESTOP; nothing else went out
    cmds += next_commands(fake_rig, spin_until, 1)
    assert bridge.link.estopped and bridge.link.estop_reason == "~/estop service"
    assert [(c.step, c.voltage, c.flags) for c in cmds] == [(8, 0.0, rp.CMD_ESTOP)]
    assert spin_until(lambda: seen.diag().get("bound_writer") == new, 5.0)
    assert seen.diag()["rebinds"] == "1" and seen.diag()["estopped"] == "true"
    # Only /plant/rearm clears it; the new controller then drives the coil.
    r = call_trigger(
        seen.node, spin_until, "/plant/rearm", lambda: ctl.publish(command(new, 7, 6.0))
    )
    assert r.success, r.message
    ctl.publish(command(new, 7, 6.0))
    (got,) = next_commands(fake_rig, spin_until, 1)
    assert (got.voltage, got.flags) == (6.0, rp.CMD_ENABLE | rp.CMD_REARM)


def test_a_missing_or_unsafe_key_file_is_refused(
    add_node: Callable[..., Any], tmp_path: Path
) -> None:
    with pytest.raises(ParamError, match="key_file: rig key file .* does not exist: generate"):
        add_node(BridgeNode, key_file=str(tmp_path / "none.key"), bind_port=0)
    loose = tmp_path / "loose.key"
    loose.write_text(KEY.hex())
    loose.chmod(0o644)
    with pytest.raises(ParamError, match="mode 0644.*chmod 600"):
        add_node(BridgeNode, key_file=str(loose), bind_port=0)


def test_bad_start_up_parameters_are_refused_naming_them(add_node: Callable[..., Any]) -> None:
    with pytest.raises(ParamError, match="bind_address='nowhere..' is not valid"):
        add_node(BridgeNode, key_file=KEY_FILE, bind_address="nowhere..", bind_port=0)
    with pytest.raises(ParamError, match=r"rig_port"):
        add_node(BridgeNode, key_file=KEY_FILE, rig_port=0, bind_port=0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        with pytest.raises(ParamError, match="cannot be bound"):
            add_node(BridgeNode, key_file=KEY_FILE, bind_port=busy.getsockname()[1])


def test_a_refused_or_destroyed_node_leaves_nothing_in_the_graph(
    add_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    """A node whose constructor raises is destroyed before the error goes on
    (msbs_graph.shutdown), and a destroyed lifecycle node takes its state machine with it
    (rclpy_typed.destroy). Before, both stayed in the graph as a live `plant` with its
    lifecycle services (a refused one also with its e-stop) for as long as the object lived:
    a refused one until the garbage collector found it, so every later test in the process
    saw it. The collector is held off here, so only the node's own destruction can clear it.
    (A refused plant_sim and controller: tests/graph/test_nodes.py.)"""
    import gc

    look = add_node("look")

    def plant_listed() -> list[str]:
        """The node `plant` and its services in the graph; not ~/get_type_description, which
        rclpy (Jazzy) itself keeps listed while a destroyed node's object lives, a plain
        Node's too."""
        nodes = [name for name, _ in look.get_node_names_and_namespaces() if name == "plant"]
        services = [
            name
            for name, _ in look.get_service_names_and_types()
            if name.startswith("/plant/") and name != "/plant/get_type_description"
        ]
        return nodes + services

    gc.disable()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
            busy.bind(("127.0.0.1", 0))
            with pytest.raises(ParamError, match="configure failed: .* cannot be bound"):
                add_node(BridgeNode, key_file=KEY_FILE, bind_port=busy.getsockname()[1])
        with pytest.raises(ParamError, match="rig_port"):
            add_node(BridgeNode, key_file=KEY_FILE, rig_port=0, bind_port=0)
        assert spin_until(lambda: "look" in look.get_node_names(), 10.0)
        assert plant_listed() == [], plant_listed()
        values = {"key_file": KEY_FILE, "bind_port": 0, "rig_port": 9}  # 9: discard
        # Not the fixture's: destroyed here, and still referenced after.
        kept = BridgeNode(context=look.context, parameter_overrides=overrides(values))
        assert spin_until(lambda: "/plant/estop" in plant_listed(), 10.0)
        kept.destroy_node()
        assert plant_listed() == [], plant_listed()
    finally:
        gc.enable()


def test_a_rig_step_of_all_ones_cannot_break_the_estop(
    add_node: Callable[..., Any], fake_rig: FakeRig, spin_until: Callable[..., bool]
) -> None:
    """A well-formed SAMPLE with step 2^64-1 (the wire's "no step"): published, and the
    e-stop and the stale 0 V still go out (regression: RigLink.last_step)."""
    bridge = add_node(
        BridgeNode, key_file=KEY_FILE, bind_port=0, rig_port=fake_rig.port, sample_timeout=0.05
    )
    shake_hands(fake_rig, bridge, spin_until)
    fake_rig.sample(rp.NO_STEP)
    assert spin_until(lambda: bridge.link.counters.stale_events == 1, 5.0)
    assert call_trigger(add_node("caller"), spin_until, "/plant/estop").success
    cmds = commands_for(fake_rig, 0.1)
    assert cmds and all(c.voltage == 0.0 and c.step == rp.NO_STEP - 1 for c in cmds)
    assert cmds[-1].flags & rp.CMD_ESTOP and bridge.loop_errors == 0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_process_sends_zero_volt_and_exits_cleanly_on_signal(
    sig: signal.Signals, fake_rig: FakeRig
) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "msbs_rig.bridge_node",
            "--ros-args",
            "-p",
            "bind_port:=0",
            "-p",
            f"rig_port:={fake_rig.port}",
            "-p",
            "sample_timeout:=5.0",
            "-p",
            f"key_file:={KEY_FILE}",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    try:
        fake_rig.sock.settimeout(20.0)
        data, fake_rig.host = fake_rig.sock.recvfrom(2048)  # the bridge's first HELLO
        hello = rp.decode(data, KEYS)
        assert isinstance(hello, rp.Hello)
        fake_rig.handshake(hello.nonce, hello.challenge)
        for k in range(3):
            fake_rig.sample(40 + k)
        time.sleep(0.3)
        assert commands_for(fake_rig, 0.05) == []  # no controller: nothing but HELLOs
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=15)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err, err
    cmds = commands_for(fake_rig, 0.5)
    assert [(c.step, c.voltage) for c in cmds] == [(42, 0.0)]
    logs = out + err
    assert "sent 0 V for step 42 on the way out" in logs and "samples=3" in logs
    assert logs.count("link ok") == 1  # one line per state change, not per sample


# -- live fuzz ------------------------------------------------------------------------------
def test_live_bridge_fuzz(
    add_node: Callable[..., Any],
    listen: Callable[..., Listener],
    fake_rig: FakeRig,
    spin_until: Callable[..., bool],
) -> None:
    """Random and mutated datagrams (hypothesis) at the running bridge's UDP port, from
    the rig's address, with genuine samples mixed in. No exception escapes, the counters
    add up, and the topics carry exactly the samples a reference model of the protocol
    rules accepts: nothing malformed, nothing twice, nothing stale."""
    bridge = add_node(
        BridgeNode, key_file=KEY_FILE, bind_port=0, rig_port=fake_rig.port, sample_timeout=10.0
    )
    seen = listen(POSITION, CURRENT, STATE)
    assert spin_until(lambda: all(o.pub.get_subscription_count() >= 1 for o in bridge.outlets), 5.0)
    model = ReferenceModel(bridge.link.nonce, bridge.link.endpoint.challenge)
    c = bridge.link.counters
    with bridge.lock:  # the handshake, also fed to the model
        fake_rig.host = bridge.link.address
        model.feed(fake_rig.handshake(bridge.link.nonce, bridge.link.endpoint.challenge))
    assert spin_until(lambda: bridge.link.bound, 5.0)
    session = fake_rig.ep.mac
    sent = 1
    start = time.perf_counter()

    @settings(max_examples=90, deadline=None, derandomize=True, database=None)
    @given(mutations)
    def run(m: Mutations) -> None:
        nonlocal sent
        batch = mutants(m, seq=fake_rig.seq, session=session)
        fake_rig.seq += 1
        for i in range(0, len(batch), 32):  # stay well inside the socket buffer
            chunk = batch[i : i + 32]
            chunk.append(
                fake_rig.encode(
                    rp.Sample(fake_rig.seq, 0.15, 1.0, 0.0, rp.NO_STEP, 0), fake_rig.seq
                )
            )  # a genuine sample
            chunk.append(
                fake_rig.encode(
                    rp.Sample(0, 0.15, 1.0, 0.0, rp.NO_STEP, 0), (fake_rig.seq - 2**20) & rp.U32
                )
            )  # a replay
            fake_rig.seq += 1
            for data in chunk:
                fake_rig.send_raw(data)
                model.feed(data)
            sent += len(chunk)
            deadline = time.monotonic() + 5.0
            while c.received < sent and time.monotonic() < deadline:
                time.sleep(0.0005)
            assert c.received == sent

    run()
    assert spin_until(
        lambda: (
            len(seen.position)
            == len(seen.current)
            == len(seen.state)
            == bridge.forwarded
            == c.samples
        ),
        10.0,
    )
    wall = time.perf_counter() - start
    assert bridge.loop_errors == 0 and bridge._thread.is_alive()  # nothing escaped
    bridge.stop_link()  # its last 0 V: under whatever limit the fuzzed HELLOs announced
    last = commands_for(fake_rig, 0.2)
    assert last and all(abs(cmd.voltage) <= 110.0 for cmd in last)
    print(
        f"live bridge fuzz: {sent} datagrams in {wall:.1f} s, published {len(seen.state)} "
        f"samples, dropped {c.dropped}: "
        + ", ".join(f"{r}={getattr(c, r)}" for r in DROP_REASONS if getattr(c, r))
    )
    assert sent >= 10_000 and c.received == sent and c.consistent()
    assert bridge.markers == 0 and len(model.samples) > 300

    def same(a: float, b: float) -> bool:
        return a == b or (math.isnan(a) and math.isnan(b))

    want = model.samples
    assert len(seen.position) == len(seen.current) == len(seen.state) == len(want)
    for s, p, i, st in zip(want, seen.position, seen.current, seen.state, strict=True):
        assert p[0] == i[0] == st.step == s.step
        assert same(p[1], s.measured_position) and p[2] == s.position_valid
        assert same(i[1], s.measured_current) and i[2] == s.current_valid
        assert same(st.position, s.measured_position) and st.voltage == s.voltage
        assert st.in_gap == (not s.status & rp.ST_OUT_OF_GAP)


@pytest.mark.own_domain
def test_a_second_position_publisher_is_flagged(
    add_node: Callable[..., Any],
    listen: Callable[..., Listener],
    fake_rig: FakeRig,
    spin_until: Callable[..., bool],
) -> None:
    """On a rig the bridge is the CCD: a ccd_sensor (or anything) also publishing the
    position would feed the loop a second stream, and the diagnostics say so. On a domain
    of its own: in the session's, an earlier test's vanished writer stayed listed (as
    _NODE_NAME_UNKNOWN_) for more than 30 s in a loaded CI run."""
    bridge = add_node(BridgeNode, key_file=KEY_FILE, bind_port=0, rig_port=fake_rig.port)
    seen = listen()

    def others() -> list[str]:
        infos = bridge.get_publishers_info_by_topic(POSITION)
        return [i.node_name for i in infos if i.node_name != bridge.get_name()]

    assert spin_until(lambda: seen.diag().get("position_publishers") == "1", 10.0), (
        f"other position publishers: {others()}"
    )
    add_node("ccd_sensor").create_publisher(PositionMeasurement, POSITION, 10)
    assert spin_until(lambda: seen.diag().get("position_publishers") == "2", 5.0)
    level, message, _ = seen.diagnostics[-1]
    assert level == 1 and "do not run ccd_sensor with the bridge" in message
