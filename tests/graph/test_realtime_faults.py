"""The real-time fault suite: each fault of issue 22's table, as it happens.

Every case is a real-time `msbs run` with a bag, in the rig split (`--compose pairs`: the
plant side, plant + CCD, and the control side, estimator + controller, in a process each, so
the controller's process can be frozen or killed on its own); the frozen-CCD case runs one
process per node. Why not one process per node throughout: on this project's 2-vCPU
machines its SCHED_FIFO processes took about 1.8 CPUs, past the kernel's real-time budget
(sched_rt_runtime_us 950000 of 1000000: 95 % of each CPU), and the kernel then stopped every
SCHED_FIFO task for ~50 ms at a time ("sched: RT throttling activated"; the host witness saw
50-54 ms stalls on both CPUs): the controller stalled past its hold in fault-free runs, and
CI failed on runs that said nothing about the fault. The rig split takes about 1.2 CPUs. A
run that fails during a stall the witness measures anyway is run again
(tests/host_witness.py). The fault is made from outside the nodes, while the run
runs: a node stopped with SIGSTOP or killed, a second writer published from this test's
own node on the run's domain, a forged input from a forger process beside the run
(tests/forger.py), an e-stop through the plant's service.
Each case is judged by what the coil got (the voltage the plant applied, from the bag's
/msbs/plant/state), the rod (in_gap), the nodes' final diagnostics and the run's exit
code and named failure (docs/graph.md, "Fault table").
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from host_witness import retried_on_host_stall
from realtime_run import Forgery, MsbsRun, ProbeThread
from realtime_run import wait_for as _wait_for
from trigger_call import call_trigger, polled

import msbs_bag as bag
from msbs import topics
from msbs_bringup.node_registry import NODES
from msbs_graph import middleware

pytestmark = pytest.mark.slow

U_MAX = 110.0
# A second writer's step index, ahead of the probe's newest (_rogue_command): more than a
# loaded machine's probe lags the plant, so that one the guard took would be applied.
AHEAD = 500
# The plant side's hold in these runs: 0.1 s, not the default 25 ms, so that a loaded
# machine's stall of a healthy controller (separate processes: tens of ms) is not taken
# for the fault; the 0.3 s freeze still outlasts hold and ramp.
HOLD = ("--set", "command_hold=0.1")
HOLD_STEPS = 200
RAMP_STEPS = 100  # safe_ramp 50 ms
VERDICT_FAILED = 3  # msbs run: the run failed its verdict
# Set to a path, every run of the suite appends its row of the fault table there (JSON
# lines: Run._record), so that the table of docs/graph.md is re-measured by running it.
TABLE_ENV = "MSBS_FAULT_TABLE"
TABLE_KEYS = (
    "watchdog_trips",
    "safe_steps",
    "safe_output_steps",
    "degraded_steps",
    "held_commands",
    "refused_commands",
    "refused_unseen",
    "estopped",
    "estop_reason",
)


# ------------------------------------------------------------------------ the run
class Run(MsbsRun):
    """A real-time `msbs run` in its own process group, with its bag and node logs."""

    def __init__(
        self, tmp: Path, *args: str, duration: float = 3.0, compose: str = "pairs"
    ) -> None:
        self.tmp = tmp
        self.bag = tmp / "bag"
        super().__init__(
            [
                sys.executable,
                "-m",
                "msbs_bringup.cli",
                "run",
                "--json",
                "--quiet",
                *(("--compose", compose) if compose else ()),
                "--scenario",
                "square",
                "--controller",
                "dfcf",
                "--duration",
                str(duration),
                "--bag",
                str(self.bag),
                *args,
            ],
            tmp,
        )

    @property
    def summary(self) -> dict[str, Any]:
        """The run's JSON summary (empty until `finish`)."""
        return self.out

    def wait_log(self, node: str, text: str, timeout: float = 180.0) -> None:
        _wait_for(lambda: text in self.log(node), timeout, f"{node}: {text!r}")

    def started(self) -> None:
        self.wait_log("plant", "starting at step 0")

    def pid_of(self, node: str) -> int:
        """The pid of the process that runs `node`: its own executable, or the
        loop_container whose --nodes holds it."""
        return self.pid_of_member(node, {row[2]: row[1] for row in NODES}[node])

    def finish(self, timeout: float = 600.0) -> Run:
        super().finish(timeout)
        if os.environ.get(TABLE_ENV):
            self._record(Path(os.environ[TABLE_ENV]))
        return self

    def _record(self, path: Path) -> None:
        """One line of the fault table (docs/graph.md) for this run, appended to `path`:
        the case, the exit code and failures, the plant's guard counters and what the
        coil got (from the bag)."""
        verdict = self.summary.get("verdict") or {}
        row: dict[str, Any] = {
            "case": os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0],
            "code": self.code,
            "failures": [f["kind"] for f in verdict.get("failures", [])],
        }
        try:
            plant = self.plant()
            row.update({k: plant.get(k) for k in TABLE_KEYS})
            u = self.states()["voltage"]
            row.update(steps=len(u), max_abs_u=float(np.abs(u).max()))
            row["at_110V"] = int(np.sum(np.abs(u) >= U_MAX))
            nonzero = np.nonzero(u)[0]
            row["zero_from"] = int(nonzero[-1]) + 1 if len(nonzero) else 0
        except (AssertionError, KeyError, OSError, ValueError) as exc:
            row["unread"] = str(exc)[:200]
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")

    def plant(self) -> dict[str, str]:
        return _node(self.summary, "plant")

    def states(self) -> dict[str, np.ndarray]:
        st = bag.read_series(self.bag, topics=[topics.STATE])[topics.STATE]
        order = np.argsort(st["step"])
        return {k: v[order] for k, v in st.items()}

    def failures(self) -> str:
        return self.verdict_failures() + " " + str(self.summary.get("failure"))


def _node(summary: dict[str, Any], name: str) -> dict[str, str]:
    for key, kv in summary.get("nodes", {}).items():
        if key.rsplit("/", 1)[-1] == name:
            return dict(kv)
    raise AssertionError(
        f"no diagnostics of {name} in the summary: {list(summary.get('nodes', {}))}"
    )


# ------------------------------------------------------------------------ the probe
class Probe(ProbeThread):
    """This test's own node on the run's domain: it watches the plant's steps, injects
    messages and calls services, spun by a thread of its own."""

    def __init__(self, ros_context: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.node import Node

        from msbs_graph import qos
        from msbs_graph.process import make_executor
        from msbs_interfaces.msg import PlantState

        super().__init__()  # spin_once waits up to 10 ms itself: no pause between
        # Light, as the loop's nodes are (no parameter services, the EventsExecutor): it
        # takes two 2 kHz streams, and a SingleThreadedExecutor on a loaded machine took
        # one sample in ten to twenty of them (best effort, depth 1: the rest replaced).
        self.node = Node(
            "fault_probe", context=ros_context, start_parameter_services=False, enable_rosout=False
        )
        self.executor: Any = make_executor("events", ros_context)
        self.executor.add_node(self.node)
        self.node.create_subscription(
            PlantState, topics.STATE, self._on_state, qos.input_qos(lockstep=False)
        )
        # The nodes' latest 1 Hz reports (name: key -> value), for conditions on them.
        self.reports: dict[str, dict[str, str]] = {}
        self.node.create_subscription(
            DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, qos.diagnostics_qos()
        )
        self.start()

    def reset(self) -> None:
        """Forget the last run (a new attempt: retried_on_host_stall)."""
        self.step, self.step_at = -1, time.monotonic()
        self.reports = {}

    def _on_state(self, msg: Any) -> None:
        if msg.step > self.step:
            self.step, self.step_at = msg.step, time.monotonic()

    def _on_diagnostics(self, msg: Any) -> None:
        for status in msg.status:
            name = status.name.rsplit("/", 1)[-1]
            self.reports[name] = {kv.key: kv.value for kv in status.values}

    def reported(self, node: str, key: str, text: str) -> bool:
        """Whether `node`'s latest report has `text` in its `key`."""
        return text in self.reports.get(node, {}).get(key, "")

    def once(self) -> None:
        self.executor.spin_once(timeout_sec=0.01)

    def call(self, service: str, timeout: float = 30.0) -> Any:
        return call_trigger(self.node, polled, service, wait=timeout, answer=timeout)

    def flood(
        self, topic: str, make: Callable[[int], Any], msg_type: type, until: Callable[[], bool]
    ) -> int:
        """Publish make(i) on topic at about 1 kHz until until(), or until the plant's
        steps stopped (ProbeThread.flood); the count sent."""
        pub = self.node.create_publisher(msg_type, topic, 10)
        return super().flood(pub.publish, make, until)

    def close(self) -> None:
        self.stop()
        self.executor.shutdown()
        self.node.destroy_node()
        self.raise_error()  # a callback's error ended the spin: the test fails


@pytest.fixture
def probe(ros_context: Any) -> Iterator[Probe]:
    p = Probe(ros_context)
    try:
        yield p
    finally:
        p.close()


def _rogue_command(voltage: float, identity: str, probe: Probe) -> Callable[[int], Any]:
    """A second writer's command: `voltage` for a step AHEAD past the newest the probe saw,
    so that one the guard took would be applied (an older step's never replaces a newer)."""
    from msbs_interfaces.msg import CoilCommand

    def make(i: int) -> Any:
        m = CoilCommand(sample_index=probe.step + AHEAD, voltage=voltage)
        m.header.frame_id = identity
        return m

    return make


# ------------------------------------------------------------------------ judging
def landing(u: np.ndarray, after: int) -> tuple[int, int, int]:
    """The plant's landing after step `after` (the controller gone): (first held step,
    first ramp step, first 0 V step of the 0 V tail), checked: at most HOLD_STEPS held, a
    linear ramp of at most RAMP_STEPS towards 0 V that never grows, then 0 V to the end."""
    nonzero = np.nonzero(u != 0.0)[0]
    zero = int(nonzero[-1]) + 1 if len(nonzero) else 0
    assert zero > after, f"the coil was at 0 V from step {zero}, before the fault at {after}"
    # A CI host's probe lagged the plant by ~2 s: a fault made late in a run can leave no
    # room for the landing, which is then not judged as a wrong one.
    assert zero < len(u), (
        f"the coil was at {u[-1]:g} V at the run's last step {len(u) - 1}: the landing "
        f"did not end within the run (the fault came after step {after})"
    )
    j = zero - 1  # walk back over the ramp: each step larger than the next, same sign
    while j > after and abs(u[j - 1]) > abs(u[j]) and u[j - 1] * u[j] > 0:
        j -= 1
    held = u[j]  # the last held step; the ramp is u[j + 1 : zero]
    h = j  # walk back over the hold: the same voltage repeated
    while h > after and u[h - 1] == held:
        h -= 1
    ramp = u[j + 1 : zero]
    j += 1
    assert j - h <= HOLD_STEPS + 2, f"held {j - h} steps (bound {HOLD_STEPS})"
    assert len(ramp) <= RAMP_STEPS + 1, f"ramp of {len(ramp)} steps (bound {RAMP_STEPS})"
    step = abs(held) / (RAMP_STEPS + 1)
    np.testing.assert_allclose(np.abs(np.diff(np.r_[held, ramp, 0.0])), step, rtol=0.02)
    return h, j, zero


# ------------------------------------------------------------------------ the cases
@retried_on_host_stall()
def test_fault_free_default_run_is_ok_and_never_safe(tmp_path: Path) -> None:
    run = Run(tmp_path, "--late-limit", "100", compose="").finish()
    assert run.code == 0, run.err[-4000:]
    plant = run.plant()
    assert plant["safe_steps"] == "0" and plant["safe_output_steps"] == "0", plant
    assert plant["watchdog_trips"] == "0" and plant["estopped"] == "false"
    assert plant["refused_commands"] == "0"
    st = run.states()
    assert np.all(st["in_gap"]) and np.all(np.abs(st["voltage"]) < U_MAX)


@pytest.mark.parametrize("freeze_s", [0.3, 2.0])
@retried_on_host_stall()
def test_a_frozen_controller_is_held_then_ramped_and_latched(
    tmp_path: Path, probe: Probe, freeze_s: float
) -> None:
    run = Run(tmp_path, "--late-limit", "100", *HOLD, duration=6.0)
    try:
        run.started()
        probe.at_step(2000)
        pid = run.pid_of("controller")
        os.kill(pid, signal.SIGSTOP)
        t0 = time.monotonic()
        _wait_for(lambda: time.monotonic() - t0 >= freeze_s, freeze_s + 5, "the freeze")
        os.kill(pid, signal.SIGCONT)
    finally:
        run.finish()
    # Failed its verdict (3); a loaded machine can also leave the recorder or the last
    # steps behind (exit 1, "the bag lost messages" or "not reached": a full suite did),
    # the verdict's failures the same.
    assert run.code == VERDICT_FAILED or (
        run.code == 1 and ("the bag lost messages" in run.err or "not reached" in run.err)
    ), run.err[-4000:]
    assert "watchdog" in run.failures() or "e-stop" in run.failures(), run.failures()
    plant = run.plant()
    assert plant["watchdog_trips"] == "1" and plant["estopped"] == "true", plant
    assert "command watchdog" in plant["estop_reason"]
    stopped_at, _ = _silence_in(run, topics.COMMAND)  # the last command before the freeze
    u = run.states()["voltage"]
    _, _, zero = landing(u, stopped_at - 200)  # it bounds the hold and the ramp
    # Landed from the freeze on: 25 ms of slack for the last command's way to the coil.
    assert zero - stopped_at < HOLD_STEPS + RAMP_STEPS + 50
    # The controller came back: it follows the plant's latch, and its commands are held
    # at the plant, never applied.
    assert int(plant["held_commands"]) > 0
    assert _node(run.summary, "controller")["estopped"] == "true"


def _passed(t: float) -> bool:
    """Whether the monotonic clock has passed `t`."""
    return time.monotonic() >= t


@retried_on_host_stall()
def test_a_stopped_reader_cannot_block_the_plants_process(tmp_path: Path) -> None:
    # Fast DDS's shared-memory port is a queue behind an interprocess mutex that the
    # reading process takes too: a reader stopped while its listener holds it blocked
    # its writer's publish for the whole stop (bench/bench_frozen_reader.py: 1-2 stops
    # in 50 blocked 301 ms; a stopped balance once starved the plant of commands). So the
    # loop's processes have no shared memory at all (msbs_graph.middleware.
    # without_shared_memory), judged from outside by what they map, while the runner
    # keeps it; and a reader of the loop, the balance's process, is stopped 20 times.
    # 30 s: the stops take 9 s quiet, and over 20 s under DEVELOPERS.md's load (this
    # process starved); HOLD: a loaded machine's stall of the healthy controller is not
    # this fault.
    run = Run(tmp_path, "--late-limit", "100", *HOLD, duration=30.0)
    stops = []
    try:
        run.started()
        balance = run.pid_of("balance")
        for node in ("plant", "controller", "balance"):
            assert middleware.maps_shared_memory(run.pid_of(node)) is False, node
        assert middleware.maps_shared_memory(run.proc.pid), "the runner keeps shared memory"
        began = time.monotonic()
        for _ in range(20):
            alive = run.proc.poll() is None and Path(f"/proc/{balance}").exists()
            assert alive, (
                f"the run ended after {len(stops)} stops in {time.monotonic() - began:.1f} s"
            )
            os.kill(balance, signal.SIGSTOP)
            t0 = time.monotonic()
            _wait_for(partial(_passed, t0 + 0.25), 5.0, "the stop")
            os.kill(balance, signal.SIGCONT)
            stops.append(time.monotonic() - t0)
            _wait_for(partial(_passed, time.monotonic() + 0.2), 5.0, "the run between stops")
    finally:
        run.finish()
    assert run.code == 0, run.err[-4000:]
    plant_report = run.plant()
    assert plant_report["watchdog_trips"] == "0" and plant_report["safe_steps"] == "0"
    # The plant never stood still for a stop: the recorder (a process of its own) wrote
    # its states without a gap the length of one (0.25 s).
    st = bag.read_series(tmp_path / "bag", topics=[topics.STATE])[topics.STATE]
    gaps = np.diff(np.sort(st["log_time_ns"])) * 1e-9
    assert gaps.max() < 0.2, f"the plant's states stopped for {gaps.max():.3f} s"
    assert np.all(st["in_gap"])


@retried_on_host_stall()
def test_a_killed_controller_lands_the_model_and_the_run_names_it(
    tmp_path: Path, probe: Probe
) -> None:
    # 6 s: the kill comes at the probe's step 2000, which on a loaded CI host lagged the
    # plant's by ~2 s; the landing (0.15 s) must still fit in the run.
    run = Run(tmp_path, "--late-limit", "100", *HOLD, duration=6.0)
    try:
        run.started()
        probe.at_step(2000)
        killed_at = probe.step
        os.kill(run.pid_of("controller"), signal.SIGKILL)
    finally:
        run.finish()
    # Failed its verdict (3); a loaded machine can also leave the recorder behind (exit 1,
    # "the bag lost messages": a full suite did), the verdict's failures the same.
    assert run.code == VERDICT_FAILED or (run.code == 1 and "the bag lost messages" in run.err), (
        run.err[-4000:]
    )
    assert "controller" in run.failures(), run.failures()
    u = run.states()["voltage"]
    landing(u, killed_at - 200)  # held, ramped, then 0 V (its bounds)
    assert run.plant()["estopped"] == "true"


@pytest.mark.parametrize(
    ("identity", "compose"),
    [("", "pairs"), ("/controller#1-forged", "pairs"), ("/intruder#2-x", "pairs"), ("/x#3-y", "")],
)
@retried_on_host_stall()
def test_a_second_writer_never_reaches_the_coil(
    tmp_path: Path, probe: Probe, identity: str, compose: str
) -> None:
    from msbs_interfaces.msg import CoilCommand

    # compose "": the default layout, the loop in one process, whose plant reads commands
    # from DDS only once the graph shows a writer elsewhere (msbs_graph.local_bus); pairs:
    # the plant's reader is DDS's from the start, and the rogue's first commands still go
    # out before discovery has matched it.
    # 6 s, the flood 1 s of wall time from the probe's step 1000: on a loaded machine the
    # probe (normal scheduling) saw the plant's steps late and in jumps (a flood until its
    # step 3000 sent 0-3 commands), and the plant must still be taking commands when the
    # flood ends, so that every one sent is accounted for.
    run = Run(tmp_path, "--late-limit", "100", *HOLD, compose=compose, duration=6.0)
    try:
        run.started()
        probe.at_step(1000)
        t0 = time.monotonic()
        sent = probe.flood(
            topics.COMMAND,
            _rogue_command(U_MAX, identity, probe),
            CoilCommand,
            until=lambda: time.monotonic() - t0 >= 1.0,
        )
    finally:
        run.finish()
    # How many the probe sends depends on the CPU its process gets: in a 1 s flood at
    # normal scheduling beside the FIFO loop, 4 to 462 here; lifted to FIFO 60 it starved the
    # loop (the controller's safe output reached the coil in every such run). Any number
    # tests the guard: every one is accounted for below, none reaches the coil.
    assert sent > 0
    st = run.states()
    plant = run.plant()
    # The coil never got the rogue's 110 V unless the bound controller commanded exactly
    # that itself (before: 256-501 steps at 110 V). (Other voltages may be the plant's own
    # hold and ramp, if a loaded machine stalled the healthy controller.)
    cmd = bag.read_series(run.bag, topics=[topics.COMMAND])[topics.COMMAND]
    bound = cmd["frame_id"] == plant["bound_writer"]
    # The bound controller's commands as the bag holds them (a full suite's host stalled
    # the separate processes to 326 in one run): enough to know its voltages; fewer could
    # only fail the check below, never pass it wrongly.
    assert bound.sum() > 100
    ours = set(cmd["voltage"][bound].tolist())
    rogue = [u for u in st["voltage"].tolist() if u == U_MAX and u not in ours]
    assert not rogue, f"{len(rogue)} steps at the rogue's {U_MAX} V"
    assert int(plant["refused_commands"]) > 0, plant
    assert (identity or "<no identity>") in plant["refused_writers"]
    # Every command the rogue sent is accounted for: refused, or never received (its DDS
    # sequence numbers skipped: sent before the plant's reader matched it, or lost on the
    # way). Before: a writer appearing beside a composed loop had its first ~0.5 s of
    # commands neither applied nor counted.
    accounted = int(plant["refused_commands"]) + int(plant["refused_unseen"])
    assert accounted == sent, (sent, plant["refused_commands"], plant["refused_unseen"])
    # Refused is the guard doing its job: no failure of the run comes from the writer. (A
    # loaded machine may still stall the healthy controller of separate processes past
    # the hold: then the plant's own watchdog lands the model, never anything the rogue
    # sent; a full loaded suite saw that once.)
    assert "node_lost" not in run.failure_kinds(), run.failures()
    if plant["estopped"] == "true":
        assert "command watchdog" in plant["estop_reason"], plant["estop_reason"]


@retried_on_host_stall()
def test_an_estop_holds_zero_volts_against_a_rogue_writer(tmp_path: Path, probe: Probe) -> None:
    from msbs_interfaces.msg import CoilCommand

    run = Run(tmp_path, "--late-limit", "100", *HOLD)
    try:
        run.started()
        probe.at_step(1000)
        answer = probe.call("/plant/estop")
        assert answer.success, answer.message
        latched_at, t0 = probe.step, time.monotonic()
        probe.flood(
            topics.COMMAND,
            _rogue_command(30.0, "/controller#3-rogue", probe),
            CoilCommand,
            # Both: the probe's steps come late and in jumps on a loaded machine.
            until=lambda: probe.step >= latched_at + 1500 and time.monotonic() - t0 >= 0.75,
        )
    finally:
        run.finish()
    assert run.code == VERDICT_FAILED and "e-stop" in run.failures(), run.failures()
    st = run.states()
    after = st["step"] > run.latched_at()
    assert after.sum() > 1000 and np.all(st["voltage"][after] == 0.0)
    assert run.plant()["estopped"] == "true"
    assert "~/estop" in run.plant()["estop_reason"]


@retried_on_host_stall()
def test_an_estop_survives_a_respawned_controller(tmp_path: Path, probe: Probe) -> None:
    run = Run(tmp_path, "--late-limit", "100", *HOLD, "--respawn", duration=15.0)
    try:
        run.started()
        probe.at_step(1000)
        assert probe.call("/controller/estop").success
        probe.at_step(probe.step + 20)
        os.kill(run.pid_of("controller"), signal.SIGKILL)
        # The new controller is up when it logs its identity a second time.
        _wait_for(
            lambda: run.log("controller").count("commands carry the writer identity") >= 2,
            120.0,
            "the respawned controller",
        )
        start = probe.step
        probe.at_step(start + 1000)  # the respawned controller runs against the latch
        os.killpg(run.proc.pid, signal.SIGINT)  # enough seen: stop the run here
    finally:
        run.finish()
    # Interrupted (130) with the verdict of the part that ran; a long respawn on a loaded
    # machine can also starve the recorder (exit 1, "the bag lost messages": the states it
    # did record still show what the coil got).
    assert "e-stop" in run.failures(), run.failures()
    assert run.code == 130 or (run.code == 1 and "the bag lost messages" in run.err), run.err
    # The controller's process restarted once (in pairs it holds the estimator too).
    restarts = run.summary["restarts"]
    assert [n for n in restarts if "controller" in n.split("+")] and set(restarts.values()) == {1}
    st = run.states()
    assert np.all(st["voltage"][st["step"] > run.latched_at()] == 0.0)
    assert run.plant()["estopped"] == "true"


@retried_on_host_stall()
def test_a_frozen_ccd_gives_the_safe_output_and_a_fresh_estimator(
    tmp_path: Path, probe: Probe
) -> None:
    # One process per node: the CCD frozen alone (in pairs it shares the plant's process).
    # 6 s: the freeze comes at the probe's step 2000, which lags the plant's on a loaded
    # machine (a 3 s run once ended before the freeze: exit 0).
    run = Run(tmp_path, "--late-limit", "100", *HOLD, compose="none", duration=6.0)
    try:
        run.started()
        probe.at_step(2000)
        pid = run.pid_of("ccd_sensor")
        os.kill(pid, signal.SIGSTOP)
        t0 = time.monotonic()
        _wait_for(lambda: time.monotonic() - t0 >= 0.3, 5.0, "the freeze")
        os.kill(pid, signal.SIGCONT)
    finally:
        run.finish()
    # Failed its verdict (3); one process per node can also leave the recorder behind
    # (exit 1, "the bag lost messages": two of three runs beside the kernel's RT
    # throttling), the verdict's failures the same.
    lost = run.code == 1 and "the bag lost messages" in run.err
    assert run.code == VERDICT_FAILED or lost, run.err[-3000:]
    assert "safe" in run.failures(), run.failures()
    frozen_at, thawed_at = _silence_in(run, topics.POSITION)
    st = run.states()
    during = (st["step"] > frozen_at + 100) & (st["step"] < thawed_at - 10)
    assert during.sum() > 100
    assert np.all(st["voltage"][during] == 0.0)  # the controller's safe output reached the coil
    assert int(run.plant()["safe_output_steps"]) > 0
    est = _node(run.summary, "disturbance_estimator")
    assert int(est["estimator_reinits"]) >= 1, est
    series = bag.read_series(run.bag, topics=[topics.ESTIMATE])[topics.ESTIMATE]
    after = (series["sample_index"] > thawed_at - 50) & series["valid"]
    # Before the fix: valid estimates of -10 and -24.8 N against a 0.3 N load.
    assert np.all(np.abs(series["disturbance_estimate"][after]) < 4.6)


def _silence_in(run: Run, topic: str) -> tuple[int, int]:
    """A frozen node's silence as its own messages in the bag show it: (the last sample
    index before it, the first after), the longest gap of the topic's sample indices.
    (The probe's step when it sent SIGSTOP lags the plant's on a loaded machine, by up
    to 2.4 s under DEVELOPERS.md's load: judged from it, steps before the freeze were
    counted in it, and runs under that load failed so.)"""
    k = np.sort(bag.read_series(run.bag, topics=[topic])[topic]["sample_index"])
    assert len(k) > 1, f"no {topic} messages in the bag"
    i = int(np.argmax(np.diff(k)))
    # 0.3 s frozen: 600 samples at 2 kHz; a plant behind its clock steps fewer.
    assert k[i + 1] - k[i] > 200, f"no silence in {topic}: its longest gap {k[i + 1] - k[i]}"
    return int(k[i]), int(k[i + 1])


def _no_failure_of_the_forgery(run: Run, near: np.ndarray) -> None:
    """A refused forgery fails nothing: the run passes, or fails only for what a loaded
    machine does to separate processes at 2 kHz (late commands, a stall's safe output
    or watchdog latch, the recorder behind), never a lost node, and never the rod while
    it was forged and 100 ms after (`near`, the states' mask: the caller asserts the
    voltage there). Measured quiet: exit 0; at load ~1 after a busy hour: the bag short
    of CCD samples, 5 safe-output steps; in a full suite, the rod lost 3 s after the
    forgery by a stall of the separate processes."""
    if run.code == 0:
        return
    st = run.states()
    assert np.all(st["in_gap"][near]), "the rod left the gap while it was forged"
    kinds = run.failure_kinds()
    allowed = {"late_commands", "safe_state", "estop", "left_gap"}
    assert run.code in (1, 3) and kinds <= allowed, run.failures()
    assert run.code == 3 or "the bag lost messages" in run.err, run.err[-3000:]


# What a forged position's failure prints of the controller's report (pytest cuts a dict).
POSITION_KEYS = (
    "out_of_range_positions",
    "held_samples",
    "invalid_samples",
    "duplicate_samples",
    "invalid_indices",
    "index_resyncs",
    "late_samples",
    "last_refusal",
    "mean_rate_hz",
)


def _counters(report: dict[str, str], *keys: str) -> str:
    """`keys` of a node's report as one line."""
    return ", ".join(f"{k}={report.get(k, '-')}" for k in keys)


@retried_on_host_stall()
def test_a_position_outside_the_gap_is_refused_and_held_over(tmp_path: Path) -> None:
    # 20 forged samples at 0.5 m (the gap is 0.24 m), every other sample from 2000 on, each
    # the CCD's next index, sent before the CCD's own.
    with Forgery("position", "--count", "20", "--readers", "controller,disturbance_estimator") as (
        forgery
    ):
        run = Run(tmp_path, "--late-limit", "100", *HOLD)
        try:
            run.started()
            forgery.result()
        finally:
            run.finish()
    ctl = _node(run.summary, "controller")
    # The controller refused it by its range and named it (before: the estimator took it,
    # a valid estimate of 10.7 N, and 20 commands at 110 V); the estimator (in the same
    # process, with its own reader of the CCD) refuses what reaches it, and gives no valid
    # estimate from it (below).
    said = f"{forgery.said()}; controller: {_counters(ctl, *POSITION_KEYS)}"
    assert int(ctl["out_of_range_positions"]) > 0, said
    assert "0.5 m outside the gap" in ctl["last_refusal"], said
    # Degraded, not chopped: each refused sample answered with the held command, unless
    # the command before it was already the safe output (a stale input: a loaded machine
    # stalled the plant side; pairs under load: 2 of 10), which an invalid sample keeps.
    held, oor = int(ctl["held_samples"]), int(ctl["out_of_range_positions"])
    assert held > 0 and held + int(ctl["invalid_samples"]) == oor, said
    # A forgery that came late is dropped, never taken for a restart of the plant.
    assert int(ctl["index_resyncs"]) == 0, said
    # No step at the supply, the rod in the gap, while it was forged and 100 ms after.
    st = run.states()
    near = (st["step"] >= forgery.first) & (st["step"] <= forgery.last + 200)
    assert near.sum() > 100 and np.all(st["in_gap"][near])
    assert not np.any(np.abs(st["voltage"][near]) >= U_MAX)
    series = bag.read_series(run.bag, topics=[topics.ESTIMATE])[topics.ESTIMATE]
    assert np.all(np.abs(series["disturbance_estimate"][series["valid"]]) < 1.5)
    _no_failure_of_the_forgery(run, near)


@retried_on_host_stall()
def test_a_forged_estimate_of_a_meganewton_is_refused(tmp_path: Path) -> None:
    # A valid-flagged 1e6 N estimate answering each sample from 2000 on: at least 100 (50
    # ms), and on until the controller's 1 Hz report names a refusal, for at most 4 s. The
    # controller reads it through its DDS reader (_controller_inputs): its estimator's
    # own come in-process.
    forging = ("--count", "100", "--readers", "_controller_inputs", "--until-refusal", "500 V")
    with Forgery("estimate", *forging) as forgery:
        # 10 s: under DEVELOPERS.md's load the plant's sample 2000 came 2.4 s late.
        run = Run(tmp_path, "--late-limit", "100", *HOLD, duration=10.0)
        try:
            run.started()
            forgery.result()
        finally:
            run.finish()
    ctl = _node(run.summary, "controller")
    # Refused by the compensation's own bound and named (before: clamped, 55-114 steps at
    # -110 V, a 17-44 mm swing, no diagnostic).
    said = (
        f"{forgery.said()}; controller: {_counters(ctl, 'compensation_refusals', 'last_refusal')}"
    )
    assert int(ctl["compensation_refusals"]) > 0, said
    assert "beyond its 500 V bound" in ctl["last_refusal"], ctl
    cmd = bag.read_series(run.bag, topics=[topics.COMMAND])[topics.COMMAND]
    assert np.all(np.abs(cmd["compensation"]) <= 500.0)  # a refused one is 0 V
    # Nothing of it reached the coil: no step pinned at the supply while it was forged and
    # 100 ms after. (A loaded machine may stall the separate processes' loop elsewhere.)
    st = run.states()
    near = (st["step"] >= forgery.first) & (st["step"] <= forgery.last + 200)
    assert near.sum() > 100 and not np.any(np.abs(st["voltage"][near]) >= U_MAX)
    _no_failure_of_the_forgery(run, near)
