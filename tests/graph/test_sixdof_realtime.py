"""`msbs run --dof 6` in real time (msbs_bringup.run_dof6_realtime; docs/model-6dof.md
Section 17): the plant's tick behind its coil guard over the ten coils, in the process
layouts of `--compose`.

The default, the four nodes composed in one process (`--compose all`), at the default 2 kHz
holds the rod, passes its verdict and says its layout in the JSON's `graph` (one process,
the monitor reading the loop trace, nothing missed). How close its plant rate comes to 2
kHz is measured beside the floor, not tested (bench/bench_sixdof_realtime.py): the step's
work in one thread fills most of the 500 us period on this 2-vCPU machine.

The faults of the one-axis fault table (docs/graph.md, "Real-time faults") that concern the
ten coils, made from outside the nodes while the run runs and judged by the voltages the
plant applied, as this test's probe node recorded its published states, and by the plant's
final report in the run's JSON:

- a SIGKILLed controller, and one stopped (SIGSTOP) for 0.3 s then let go, land the model:
  every coil held at most `command_hold`, then one linear ramp of all ten to 0 V, then 0 V
  to the end; the run exits 3 naming the e-stop and the watchdog (and, killed, the lost
  node). Both run `--compose pairs`, the control side (estimator + controller) a process
  apart from the plant side's, so that the fault leaves the plant running to land the model
  (composed in one process, the plant would die with it), at 1 kHz (`control_period` 1 ms;
  the 6-DOF loop holds with up to two periods' delay there): at 2 kHz the control process
  needs a whole CPU beside its process hop and the rod is lost before the fault
  (bench_sixdof_realtime.py --compose pairs), which is not the fault under test.
- a second writer of coil commands (110 V on every coil, with a forged identity or none)
  never reaches a coil: every one it sent is refused or never received (counted), and the
  run's verdict has nothing from it; in the default layout at 2 kHz and in pairs.
- with `--respawn`, the killed controller's process is started again, joins late and
  follows the plant's latch: the coils stay at 0 V to the end, its commands held.
- `msbs estop` (the operator's command) holds 0 V on all ten coils against a second writer
  until the run ends.
- a forged estimate of 1e6 N on x and on y (tests/forger.py estimate6, a process of its own
  above the loop, for the sample 10 ahead of C1's newest, before the estimator's own;
  estimate_axes=all) is
  refused: counted in the controller's report, never a coil at its 110 V, the run held.

Each run is a `msbs run` process of its own on this session's domain (tests/conftest.py),
with a generous `command_hold` of 0.1 s: a loaded 2-core machine stalls separate
processes tens of ms, which is not the fault under test either.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import unclean_exits
from host_witness import Unmade, retried_on_host_stall
from realtime_run import Forgery, MsbsRun, ProbeThread, wait_for

from msbs.topics import SIXDOF_COMMAND, SIXDOF_STATE

pytestmark = pytest.mark.slow

RATE_1KHZ = ("--set", "control_period=0.001")  # the killed-controller run (module docstring)
HOLD = ("--set", "command_hold=0.1")
HOLD_STEPS = 100  # command_hold 0.1 s at 1 kHz
RAMP_STEPS = 50  # safe_ramp 50 ms (its default)
KILL_STEP = 100  # the killed and frozen controller cases make their fault at the probe's step 100
FREEZE_S = 0.3  # the frozen controller's stop: longer than command_hold and the ramp
COILS = 10
U_MAX = 110.0  # every coil's chopper limit (the presets'): the second writer's voltage
# The second writer's step index, ahead of the probe's newest (Probe.flood_coils): more than
# a loaded machine's probe lags the plant, so that one the guard took would be applied.
AHEAD = 500
VERDICT_FAILED = 3


class Run(MsbsRun):
    """A real-time `msbs run --dof 6` in its own process group, its JSON read at the end."""

    def __init__(self, tmp: Path, *args: str, duration: float) -> None:
        exe = shutil.which("msbs")
        assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
        argv = [exe, "run", "--dof", "6", "--json", "--duration", str(duration)]
        super().__init__([*argv, *HOLD, *args], tmp)

    def pid_of(self, executable: str) -> int:
        """The pid of the process that runs `executable`'s node (a 6-DOF member is named by
        its executable: msbs_bringup.container)."""
        return self.pid_of_member(executable, executable)

    @property
    def graph(self) -> dict[str, Any]:
        assert "graph" in self.out, self.err[-4000:]
        return dict(self.out["graph"])

    @property
    def guard(self) -> dict[str, str]:
        return dict(self.graph["plant_guard"])

    def failures(self) -> str:
        return self.verdict_failures()


class Probe(ProbeThread):
    """This test's node on the run's domain: every plant state's step, coil voltages and
    in_gap, taken by a thread of its own from a reliable reader that no executor spins
    (nothing dispatched per message, so it keeps up with 2 kHz)."""

    def __init__(self, ros_context: Any) -> None:
        from rclpy.node import Node

        from msbs_graph import qos, wire
        from msbs_graph.endpoints import Polled
        from msbs_interfaces.msg import SixDofPlantState

        super().__init__(pause_s=0.005)  # the reader's queue holds what arrives meanwhile
        self.node = Node(
            "sixdof_rt_probe",
            context=ros_context,
            start_parameter_services=False,
            enable_rosout=False,
        )
        fields = wire.codec(SixDofPlantState).fields
        self.v0, self.gap = fields.index("voltage_0"), fields.index("in_gap")
        self.reader = Polled(self.node, SixDofPlantState, SIXDOF_STATE, qos.input_qos(True))
        self.rogue: Any = None  # a second writer of coil commands (`flood_coils`), made once
        self.voltage: dict[int, tuple[float, ...]] = {}
        self.in_gap: dict[int, bool] = {}
        self.start()

    def reset(self) -> None:
        """Forget the last attempt (retried_on_host_stall)."""
        self.voltage.clear()
        self.in_gap.clear()
        self.step = -1

    def once(self) -> None:
        while (rec := self.reader.take()) is not None:
            self.voltage[rec.step] = tuple(rec[self.v0 : self.v0 + COILS])
            self.in_gap[rec.step] = bool(rec[self.gap])
            if rec.step > self.step:
                self.step, self.step_at = rec.step, time.monotonic()

    def flood_coils(self, volts: float, identity: str, until: Callable[[], bool]) -> int:
        """As a second writer, command `volts` on every coil (header.frame_id `identity`)
        at about 1 kHz until until() or the plant stopped (ProbeThread.flood); the count.
        Each for a step AHEAD steps past the newest the probe saw: a command the guard took
        would then be applied (an older step's never replaces a newer one's)."""
        from msbs_interfaces.msg import CoilCommands

        if self.rogue is None:
            self.rogue = self.node.create_publisher(CoilCommands, SIXDOF_COMMAND, 10)

        def make(i: int) -> Any:
            m = CoilCommands(sample_index=self.step + AHEAD, voltage=[volts] * COILS)
            m.header.frame_id = identity
            return m

        return self.flood(self.rogue.publish, make, until)

    def steps_at(self, volts: float) -> list[int]:
        """The steps whose every coil had `volts` applied."""
        return [k for k, u in self.voltage.items() if all(v == volts for v in u)]

    def voltages(self) -> tuple[int, np.ndarray]:
        """(the first step seen, the coil voltages of every state from it, by step): the
        reader is reliable, so no state after the first is missing."""
        steps = sorted(self.voltage)
        assert steps, "the probe saw no state"
        first = steps[0]
        assert steps == list(range(first, first + len(steps))), "the probe missed states"
        return first, np.array([self.voltage[k] for k in steps])

    def close(self) -> None:
        self.stop()
        if self.rogue is not None:
            self.node.destroy_publisher(self.rogue)
        self.node.destroy_node()
        self.raise_error()


@pytest.fixture
def probe(ros_context: Any) -> Iterator[Probe]:
    p = Probe(ros_context)
    try:
        yield p
    finally:
        p.close()


def landing(u: np.ndarray, after: int) -> tuple[int, int, int]:
    """The landing of ten coils after step `after` (the controller gone): (first held step,
    first ramp step, first step of the 0 V tail), checked: one vector held at most
    HOLD_STEPS (+ the fresh step it answered), every coil then ramped by the same linear
    factor 1 - i / (RAMP_STEPS + 1) towards 0 V, then every coil at 0 V to the end."""
    energised = np.nonzero(np.abs(u).sum(axis=1) > 0.0)[0]
    zero = int(energised[-1]) + 1 if len(energised) else 0
    assert zero > after, f"every coil was at 0 V from step {zero}, before the fault at {after}"
    assert zero < len(u), f"the coils were not at 0 V by the last state {len(u) - 1}"
    norm = np.linalg.norm(u, axis=1)
    j = zero - 1  # walk back over the ramp: each step larger than the next, same direction
    while j > after and norm[j - 1] > norm[j] and float(u[j - 1] @ u[j]) > 0.0:
        j -= 1
    held = u[j]
    h = j  # walk back over the hold: the same ten voltages repeated
    while h > after and np.array_equal(u[h - 1], held):
        h -= 1
    ramp = u[j + 1 : zero]
    assert j - h + 1 <= HOLD_STEPS + 2, f"held {j - h + 1} steps (bound {HOLD_STEPS})"
    assert len(ramp) == RAMP_STEPS, f"a ramp of {len(ramp)} steps (safe_ramp: {RAMP_STEPS})"
    factor = 1.0 - np.arange(1, RAMP_STEPS + 1) / (RAMP_STEPS + 1)
    np.testing.assert_allclose(ramp, np.outer(factor, held), rtol=1e-9, atol=1e-12)
    return h, j + 1, zero


def _faulted_run(
    tmp_path: Path, probe: Probe, fault: Callable[[int], None], *args: str, duration: float
) -> tuple[Run, int]:
    """A 1 kHz `--compose pairs` run (module docstring) whose control process gets
    `fault(pid)` at the probe's step KILL_STEP: early (0.1 s in), since the separate control
    process on this 2-vCPU machine may lose the rod later on its own (late commands), and
    what is judged is the plant's landing once its controller is gone, not the hold before.
    The run finished, checked to have failed its verdict on the e-stop and the watchdog;
    and the probe's step at the fault."""
    run = Run(
        tmp_path,
        *("--scenario", "square", "--compose", "pairs", "--late-limit", "100", *RATE_1KHZ),
        *args,
        duration=duration,
    )
    try:
        probe.at_step(KILL_STEP)
        at = probe.step
        fault(run.pid_of("sixdof_controller"))
    finally:
        run.finish()
    assert run.code == VERDICT_FAILED, run.err[-4000:]
    failures = run.failures()
    assert "e-stop" in failures and "watchdog" in failures, failures
    guard = run.guard
    assert guard["estopped"] == "true" and guard["watchdog_trips"] == "1", guard
    assert "command watchdog" in guard["estop_reason"], guard
    assert run.graph["compose"] == "pairs", run.graph
    return run, at


def _landed(run: Run, probe: Probe, at: int) -> tuple[int, int, int]:
    """The plant's landing after the fault at the probe's step `at` (`landing`, bounded:
    held at most `command_hold`, the ramp, 0 V to the end), as the plant's steps: (first
    held, first of the ramp, first at 0 V). State k + 1 carries the voltages applied over
    period k (the guard's, per step)."""
    first, u = probe.voltages()
    assert first + len(u) >= run.graph["steps"] - 1, (first, len(u), run.graph["steps"])
    try:
        held, ramp, zero = landing(u, at - HOLD_STEPS - first)
    except AssertionError as e:  # say when the plant latched, against the fault
        raise AssertionError(
            f"{e} (the probe's steps from {first}; the fault at step {at}; "
            f"the plant: {run.guard['estop_reason']!r})"
        ) from e
    assert zero - held <= HOLD_STEPS + RAMP_STEPS + 4
    print(f"the fault at the probe's step {at}: held from {first + held}, ramp "
          f"{first + ramp}, 0 V {first + zero}")  # fmt: skip
    return first + held, first + ramp, first + zero


def _kill(pid: int) -> None:
    os.kill(pid, signal.SIGKILL)


def _freeze(pid: int) -> None:
    """Stop the process for FREEZE_S, then let it go on."""
    os.kill(pid, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        wait_for(lambda: time.monotonic() - t0 >= FREEZE_S, FREEZE_S + 5, "the freeze")
    finally:
        os.kill(pid, signal.SIGCONT)


@retried_on_host_stall()
def test_a_killed_controller_lands_the_model_and_the_run_names_it(
    tmp_path: Path, probe: Probe
) -> None:
    # 6 s: on a loaded host the probe lags the plant; the runner ends the run about a
    # second after the plant latched anyway.
    run, killed_at = _faulted_run(tmp_path, probe, _kill, duration=6.0)
    assert "disturbance_estimator+controller exited with -9" in run.failures()
    assert [x["process"] for x in run.graph["lost_nodes"]] == ["disturbance_estimator+controller"]
    _landed(run, probe, killed_at)


@retried_on_host_stall()
def test_a_killed_controller_is_started_again_and_follows_the_latch(
    tmp_path: Path, probe: Probe
) -> None:
    # --respawn: the plant lands the model while the control process starts again. Its
    # imports and warm-up took 2.75 s here quiet, 12.7-14 s under DEVELOPERS.md's load
    # (where the plant ran at 788 Hz: 10 s of steps ended just as it came up); 25 s, so
    # that it runs a while after either way.
    run, killed_at = _faulted_run(tmp_path, probe, _kill, "--respawn", duration=25.0)
    graph = run.graph
    assert graph["restarts"] == {"disturbance_estimator+controller": 1}, graph
    assert graph["lost_nodes"] == [] and "node_lost" not in run.failure_kinds(), run.failures()
    assert "disturbance_estimator+controller" not in unclean_exits(graph), graph["exit_codes"]
    assert "starting it again (restart 1" in run.err, run.err[-3000:]
    # Started again, it joined the run late and came up following the plant's latch.
    assert "controller" in graph["rejoined_at_step"], graph
    assert graph["controller"]["estopped"] == "true", graph["controller"]
    # So the coils: the landing, then 0 V to the end, the new controller's commands held.
    _landed(run, probe, killed_at)
    assert int(run.guard["held_commands"]) > 0, run.guard


@retried_on_host_stall()
def test_a_frozen_controller_is_held_then_ramped_and_latched(tmp_path: Path, probe: Probe) -> None:
    run, frozen_at = _faulted_run(tmp_path, probe, _freeze, duration=6.0)
    # Stopped, not lost: the control process came back and ran to the end.
    assert "node_lost" not in run.failure_kinds(), run.failures()
    assert run.graph["lost_nodes"] == [], run.graph
    # The controller's commands after the thaw reach the plant and are held there, never
    # applied: the latch holds every coil at 0 V to the end (`landing` checks the tail).
    assert int(run.guard["held_commands"]) > 0, run.guard
    _, _, zero = _landed(run, probe, frozen_at)
    latched = run.latched_at()
    assert abs(latched - zero) <= 2, (latched, zero)


@pytest.mark.parametrize(
    ("identity", "layout"),
    [("/controller#1-forged", ()), ("", ("--compose", "pairs", *RATE_1KHZ))],
    ids=["forged-default", "none-pairs"],
)
@retried_on_host_stall()
def test_a_second_writer_never_reaches_a_coil(
    tmp_path: Path, probe: Probe, identity: str, layout: tuple[str, ...]
) -> None:
    # The default layout (one process at 2 kHz, whose plant reads commands from DDS once
    # a writer elsewhere shows) and pairs (the plant's reader is DDS's from the start).
    run = Run(tmp_path, "--scenario", "square", "--late-limit", "100", *layout, duration=6.0)
    try:
        probe.at_step(1000)
        t0 = time.monotonic()
        sent = probe.flood_coils(U_MAX, identity, until=lambda: time.monotonic() - t0 >= 1.0)
    finally:
        run.finish()
    assert sent > 0
    guard = run.guard
    # No step had the writer's 110 V on its ten coils (the bound controller's allocation
    # never puts every coil on its limit at once).
    assert probe.steps_at(U_MAX) == [], f"{len(probe.steps_at(U_MAX))} steps at its {U_MAX} V"
    assert int(guard["refused_commands"]) > 0, guard
    assert (identity or "<no identity>") in guard["refused_writers"], guard
    # Every command it sent is accounted for: refused, or never received (sent before the
    # plant's reader matched it: DDS's sequence numbers skipped).
    accounted = int(guard["refused_commands"]) + int(guard["refused_unseen"])
    assert accounted == sent, (sent, guard)
    # Nothing in the verdict comes from the writer (a loaded machine may still stall the
    # healthy controller past the hold: then the plant's own watchdog lands the model).
    assert "node_lost" not in run.failure_kinds(), run.failures()
    if guard["estopped"] == "true":
        assert "command watchdog" in guard["estop_reason"], guard
    else:
        assert run.code == 0, run.failures()


@retried_on_host_stall()
def test_an_estop_holds_every_coil_at_zero_volts_against_a_second_writer(
    tmp_path: Path, probe: Probe
) -> None:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    # 40 s: under DEVELOPERS.md's load `msbs estop` took 7.4 s to start (rclpy's import
    # and init) before it asked, and a 6 s run had ended by then; in a loaded full suite
    # its start and the service's discovery took as long as a 20 s run (its first request
    # went out as the run's last step came, and none was answered).
    run = Run(tmp_path, "--scenario", "square", "--late-limit", "100", duration=40.0)
    try:
        probe.at_step(1000)
        # The operator's e-stop, from outside (it joins the run's domain: the session's);
        # --wait is a bound, not a pause.
        asked = probe.step
        estop = subprocess.run(
            [exe, "estop", "--wait", "60"], capture_output=True, text=True, timeout=120
        )
        # Said on failure: whether the run was still stepping when it gave up.
        assert estop.returncode == 0, (
            f"{estop.stdout}{estop.stderr} (asked at the probe's step {asked}; its newest "
            f"{probe.step}, {time.monotonic() - probe.step_at:.1f} s before the answer)"
        )
        latched_seen, t0 = probe.step, time.monotonic()
        sent = probe.flood_coils(
            30.0,
            "/controller#3-rogue",
            # Both: the probe's steps come late and in jumps on a loaded machine.
            until=lambda: probe.step >= latched_seen + 1500 and time.monotonic() - t0 >= 0.75,
        )
    finally:
        run.finish()
    assert run.code == VERDICT_FAILED and "e-stop" in run.failures(), run.failures()
    guard = run.guard
    assert guard["estopped"] == "true" and "~/estop" in guard["estop_reason"], guard
    assert sent > 0 and int(guard["refused_commands"]) > 0, (sent, guard)
    assert "/controller#3-rogue" in guard["refused_writers"], guard
    # State k + 1 carries the voltages applied over period k: from the latch on, 0 V on
    # every coil, the second writer's 1500 steps and more among them.
    latched = run.latched_at()
    after = {k: u for k, u in probe.voltage.items() if k > latched}
    assert len(after) > 1000, (latched, len(after))
    live = {k: u for k, u in after.items() if any(u)}
    assert not live, f"{len(live)} steps after the latch at {latched} had a coil energised"


@retried_on_host_stall()
def test_a_forged_estimate_of_a_meganewton_is_refused(tmp_path: Path, probe: Probe) -> None:
    # Both axes take the estimate (estimate_axes=all); the forger forges from C1's sample
    # 2000 until it has sent 100 and the controller's report names a refusal on y.
    forging = ("--count", "100", "--readers", "controller", "--until-refusal", "authority on y")
    with Forgery("estimate6", *forging) as forgery:
        run = Run(tmp_path, "--scenario", "square", "--set", "estimate_axes=all", duration=6.0)
        try:
            forgery.result()
        finally:
            run.finish()
    ctl = run.graph["controller"]
    if int(ctl["compensation_refusals"]) == 0:
        # None came before the estimator's own (a CI run: 0 of 4783, no host stall seen;
        # others 140-568 of 1151-1393): nothing to judge, so the attempt is run again.
        raise Unmade(f"no forged estimate reached the controller in time: {forgery.said()}")
    assert "authority on y" in ctl["last_refusal"], ctl
    # Nothing of it reached a coil: none at its 110 V while it was forged and 100 ms after
    # (before the refusal of lateral terms, the first forged y estimate put -110 V on
    # coil 0), and the rod held there.
    first, u = probe.voltages()
    near = u[max(forgery.first - first, 0) : forgery.last - first + 200]
    assert len(near) > 100, (first, len(u), forgery.said())
    assert float(np.abs(near).max()) < U_MAX, (float(np.abs(near).max()), forgery.said())
    gap = [probe.in_gap.get(k, False) for k in range(max(forgery.first, first), forgery.last + 200)]
    assert all(gap), "the rod left the gap while it was forged"
    assert "node_lost" not in run.failure_kinds(), run.failures()
    peak = float(np.abs(near).max())
    print(f"{forgery.said()}: {ctl['compensation_refusals']} refused, |u| <= {peak:.1f} V")


@retried_on_host_stall()
def test_the_composed_default_holds_the_rod_at_2_khz_and_names_its_layout(
    tmp_path: Path,
) -> None:
    # No --compose, no --set control_period: msbs run's default, the loop in one process at
    # 2 kHz, judged with the default late limit.
    run = Run(tmp_path, "--scenario", "square", duration=3.0).finish()
    assert run.code == 0, run.err[-4000:]
    out, graph = run.out, run.graph
    assert out["held_in_gap"] is True and out["lost"] is None, out
    assert out["verdict"]["failures"] == [], run.failures()
    assert graph["compose"] == "all", graph
    assert graph["processes"] == ["plant+pose_sensor+disturbance_estimator+controller"], graph
    assert graph["steps"] == round(3.0 / 0.0005), graph  # 2 kHz: 6000 steps of 0.5 ms
    assert graph["plant_guard"]["estopped"] == "false", graph["plant_guard"]
    assert graph["plant_guard"]["watchdog_trips"] == "0", graph["plant_guard"]
    # The monitor took every judged topic from the loop trace, nothing missed or lost.
    assert len(graph["monitor_traced"]) == 4, graph
    assert set(graph["monitor_missed"].values()) == {0}, graph["monitor_missed"]
    assert graph["monitor_trace_lost"] is None, graph
    # One process: the nodes' in-process chain answers every step before the next tick.
    assert graph["late_share_pct"] is not None and graph["late_share_pct"] <= 1.0, graph
    assert set(graph["cpu_percent"]) == {"runner", graph["processes"][0]}, graph


def _dry_run(*args: str) -> subprocess.CompletedProcess[str]:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    argv = [exe, "run", "--dof", "6", "--dry-run", "--scenario", "square", *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=120)


def test_compose_layouts_start_loop_containers_of_the_6dof_members() -> None:
    lines = {
        compose: _dry_run(*(("--compose", compose) if compose else ())).stdout.splitlines()
        for compose in (None, "all", "pairs", "none")
    }
    assert lines[None] == lines["all"] and len(lines["all"]) == 1, lines
    members = "sixdof_plant_sim,sixdof_pose_sensor,sixdof_estimator,sixdof_controller"
    assert f"/loop_container --nodes {members} " in lines["all"][0], lines["all"]
    # What the nodes of one process differ in goes to each by name.
    assert "-p plant:lockstep:=false" in lines["all"][0], lines["all"]
    assert "-p controller:lockstep:=true" in lines["all"][0], lines["all"]
    assert [line.split(" --ros-args")[0].rsplit("/", 1)[-1] for line in lines["pairs"]] == [
        "loop_container --nodes sixdof_plant_sim,sixdof_pose_sensor",
        "loop_container --nodes sixdof_estimator,sixdof_controller",
    ], lines["pairs"]
    assert len(lines["none"]) == 4 and "loop_container" not in " ".join(lines["none"])
    # --respawn: the control side a process apart (pairs), so it can be started again.
    assert _dry_run("--respawn").stdout.splitlines() == lines["pairs"]


def test_compose_values_the_6dof_graph_does_not_take_are_refused_by_name() -> None:
    bad = _dry_run("--compose", "everything")
    assert bad.returncode == 2 and not bad.stdout, bad
    assert "invalid choice: 'everything'" in bad.stderr, bad.stderr
    assert "'none', 'pairs', 'all'" in bad.stderr, bad.stderr
    lockstep = _dry_run("--lockstep", "--compose", "pairs")
    assert lockstep.returncode == 2 and not lockstep.stdout, lockstep
    assert "--compose with --dof 6 --lockstep" in lockstep.stderr, lockstep.stderr
    assert "one process per node (none) only" in lockstep.stderr, lockstep.stderr
