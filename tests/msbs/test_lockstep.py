"""The lockstep protocol (msbs.loop.lockstep) without ROS: every delivery order of the
first steps, random reordering, loss, duplication and restarts, against simulate().

A small in-memory network stands in for DDS: each publish puts one message per reader
in flight, the scheduler delivers the oldest message of any link next (a RELIABLE DDS
writer keeps its order towards each reader; messages of different topics arrive in any
order), or drops or duplicates it, and the plant's lockstep timeout fires when nothing
is in flight. The nodes are the real cores (the plant side of msbs.loop.step with its
current sensor, CcdSensor, estimator, DfcfController) behind the Sequencer with the
loop's lags (msbs.loop.step.LAGS: which sample each part sees), as the ROS nodes use
them; simulate() runs the same period as one function (Loop.step).
"""

from __future__ import annotations

import copy
import math
import random
from typing import Any

import pytest

from msbs.control.dfcf import ControllerSettings, DfcfController
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.loop.lockstep import COMPUTE, REPUBLISH, RESET, Sequencer, Stepper
from msbs.loop.simulator import settings, simulate
from msbs.loop.step import LAGS, LEADS, PlantSide
from msbs.plant.disturbance import DisturbanceSettings, make_profile
from msbs.plant.model import Plant, PlantSettings
from msbs.plant.sensors import CcdSensor, CcdSettings, CurrentSensor, CurrentSensorSettings

# topic -> readers (node, channel)
READERS = {
    "state": (("ccd", "state"),),
    "current": (("estimator", "current"), ("controller", "current")),
    "position": (("estimator", "position"), ("controller", "position")),
    "estimate": (("controller", "estimate"),),
    "command": (("plant", "command"),),
}
OUT = {"ccd": "position", "estimator": "estimate", "controller": "command"}


class Node:
    """A loop node: the Sequencer plus the core's step, as the ROS node runs them."""

    def __init__(self, name: str, values: dict[str, object], world: World) -> None:
        self.name = name
        self.values = values
        self.world = world
        self.seq = Sequencer(LAGS[name], lead=LEADS[name])
        self.core = self._core()
        self.resets = 0

    def _core(self) -> Any:
        if self.name == "ccd":
            return CcdSensor(CcdSettings.from_values(self.values))
        if self.name == "estimator":
            return make_estimator(EstimatorSettings.from_values(self.values))
        return DfcfController(ControllerSettings.from_values(self.values))

    def receive(self, channel: str, index: int, value: Any) -> None:
        for kind, step, inputs in self.seq.offer(channel, index, value):
            if kind == REPUBLISH:
                self.world.publish(OUT[self.name], step, self.seq.output(step))
            elif kind == RESET:
                self.resets += 1
                self.core = self._core()
            else:
                assert kind == COMPUTE and inputs is not None
                out = self._compute(inputs)
                self.seq.store(step, out)
                self.world.publish(OUT[self.name], step, out)

    def _compute(self, inp: dict[str, Any]) -> Any:
        if self.name == "ccd":
            return self.core.sample(inp["state"])
        if self.name == "estimator":
            (y, y_ok), (i, i_ok) = inp["position"], inp["current"]
            return self.core.update(y, i, y_ok, i_ok)
        (y, y_ok), (i, i_ok) = inp["position"], inp["current"]
        f_hat = inp["estimate"] if inp["estimate"] is not None else 0.0
        return self.core.update(y, i, f_hat, y_ok, i_ok).voltage


class World:
    """The plant, three nodes and the messages in flight between them."""

    def __init__(self, values: dict[str, object], steps: int) -> None:
        self.values = values
        self.steps = steps
        self.dt = float(values["control_period"])  # type: ignore[arg-type]
        # The plant node's half of the period: its current sensor; the CCD is a node of
        # its own, so the plant side passes the true position on (an ideal "CCD").
        self.plant = Plant(PlantSettings.from_values(values))
        amp = CurrentSensor(CurrentSensorSettings.from_values(values))
        self.side = PlantSide(self.plant, None, amp)
        self.profile = make_profile(DisturbanceSettings.from_values(values))
        self.stepper = Stepper()
        self.sent: dict[int, tuple[Any, Any]] = {}  # step -> (state, current) as published
        self.inflight: list[tuple[str, str, int, Any]] = []
        self.nodes = {n: Node(n, values, self) for n in LAGS}
        self.x: list[float] = []
        self.u: list[float] = []
        self.done = False
        self._publish_step()

    def publish(self, topic: str, index: int, value: Any) -> None:
        for node, channel in READERS[topic]:
            self.inflight.append((node, channel, index, value))

    def _publish_step(self) -> None:
        k = self.stepper.k
        self.f_d = self.profile(k * self.dt)
        x, _valid, i_m, i_ok = self.side.sample()
        self.sent[k] = (x, (i_m, i_ok))
        self.sent.pop(k - 2, None)
        self.x.append(x)
        self.publish("state", k, self.sent[k][0])
        self.publish("current", k, self.sent[k][1])

    def heads(self) -> list[int]:
        """Indices of the messages that can be delivered next: the oldest of each link."""
        links = {(m[0], m[1]): i for i, m in reversed(list(enumerate(self.inflight)))}
        return sorted(links.values())

    def deliver(self, i: int) -> None:
        node, channel, index, value = self.inflight.pop(i)
        if node != "plant":
            self.nodes[node].receive(channel, index, value)
        elif not self.done and self.stepper.answers(index):
            self.u.append(value)
            self.side.hold(value, self.f_d)
            self.stepper.advance()
            if self.stepper.k >= self.steps:
                self.done = True
            else:
                self._publish_step()

    def timeout(self) -> None:
        for k in self.stepper.resend_steps():
            state, current = self.sent[k]
            self.publish("state", k, state)
            self.publish("current", k, current)

    def restart(self, name: str) -> None:
        """The node's process dies and a new one starts: state and queues lost."""
        self.inflight = [m for m in self.inflight if m[0] != name]
        self.nodes[name] = Node(name, self.values, self)


def reference(values: dict[str, object], steps: int) -> tuple[list[float], list[float]]:
    res = simulate(values, steps * float(values["control_period"]))  # type: ignore[arg-type]
    return res.x[:steps], res.voltage[:steps]


def run_random(
    values: dict[str, object],
    steps: int,
    rng: random.Random,
    drop: float = 0.0,
    dup: float = 0.0,
    restart: dict[int, str] | None = None,
    limit: int = 200_000,
) -> World:
    """Deliver the links' messages in random order, dropping and duplicating messages at
    the given rates; restart nodes at given plant steps."""
    w = World(values, steps)
    restart = dict(restart or {})
    for _ in range(limit):
        if w.done:
            return w
        if w.stepper.k in restart:
            w.restart(restart.pop(w.stepper.k))
        if not w.inflight:
            w.timeout()
            continue
        i = rng.choice(w.heads())
        r = rng.random()
        if r < drop:
            w.inflight.pop(i)
        elif r < drop + dup:
            w.inflight.append(w.inflight[i])
            w.deliver(i)
        else:
            w.deliver(i)
    raise AssertionError(f"no progress: stuck at step {w.stepper.k} after {limit} events")


@pytest.fixture(scope="module")
def values() -> dict[str, object]:
    return settings("paper-sim", "square", "dfcf", {"ccd_noise": 2e-5, "current_noise": 0.01})


def test_sequencer_computes_in_order_whatever_the_arrival_order() -> None:
    seq = Sequencer({"position": 0, "current": 0, "estimate": 1}, lead=2)
    assert seq.offer("estimate", 0, 0.5) == []  # serves step 1; step 0 lacks y, I
    assert seq.offer("position", 1, "y1") == []
    assert seq.offer("current", 1, "i1") == []  # step 1 waits for step 0
    assert seq.offer("current", 0, "i0") == []
    acts = seq.offer("position", 0, "y0")
    assert [(a[0], a[1]) for a in acts] == [(COMPUTE, 0), (COMPUTE, 1)]
    assert acts[0][2] == {"position": "y0", "current": "i0", "estimate": None}
    assert acts[1][2] == {"position": "y1", "current": "i1", "estimate": 0.5}


def test_a_source_that_skips_steps_is_followed_and_the_gap_needs_no_estimate() -> None:
    """A rig silent for steps 3..9: the controller (lead 1) sees step 10 while waiting
    for step 3; those steps never come, so it goes on at 10 without an estimate of 9."""
    seq = Sequencer({"position": 0, "current": 0, "estimate": 1})
    for k in range(3):
        for ch in ("position", "current"):
            for kind, step, _i in seq.offer(ch, k, k):
                if kind == COMPUTE:
                    seq.store(step, k)
        seq.offer("estimate", k, 0.1)
    assert seq.next == 3
    assert seq.offer("position", 10, "y10") == []
    acts = seq.offer("current", 10, "i10")
    assert [(a[0], a[1]) for a in acts] == [(COMPUTE, 10)]
    assert acts[0][2] == {"position": "y10", "current": "i10", "estimate": None}
    assert seq.counts["skipped"] == 7
    seq.store(10, "u10")
    seq.offer("estimate", 10, 0.2)
    seq.offer("position", 11, "y11")
    acts = seq.offer("current", 11, "i11")
    assert acts[0][2] == {"position": "y11", "current": "i11", "estimate": 0.2}


def test_sequencer_republishes_a_computed_step_and_counts_duplicates() -> None:
    seq = Sequencer({"state": 0}, lead=3)
    ((_kind, step, _inputs),) = seq.offer("state", 0, 1.0)
    seq.store(step, "y0")
    assert seq.offer("state", 0, 1.0) == [(REPUBLISH, 0, None)]
    assert seq.output(0) == "y0"
    assert seq.offer("state", 2, 3.0) == []  # step 1 missing: 2 waits
    assert seq.offer("state", 2, 3.0) == []
    assert seq.counts["duplicates"] == 1 and seq.counts["republished"] == 1


def test_sequencer_late_joiner_goes_back_to_an_earlier_complete_step() -> None:
    seq = Sequencer({"position": 0, "current": 0})
    assert seq.offer("position", 41, "y41") == []
    acts = seq.offer("current", 41, "i41")
    assert [(a[0], a[1]) for a in acts] == [(COMPUTE, 41)] and seq.joined_late
    seq.store(41, "f41")
    seq.offer("current", 40, "i40")
    acts = seq.offer("position", 40, "y40")
    assert [(a[0], a[1]) for a in acts] == [(RESET, 40), (COMPUTE, 40), (COMPUTE, 41)]
    assert seq.counts["resets"] == 1


def test_sequencer_keeps_a_bounded_window_of_inputs_over_a_long_run() -> None:
    # A node that joined at step 0 keeps `keep` steps of inputs (and what lags add),
    # not the whole run: before, nothing was pruned and each step scanned every input
    # kept, so a 12,000-step run cost 204 us per step here instead of 13.
    lags = {"position": 0, "current": 0, "estimate": 1}
    seq = Sequencer(lags)
    sizes = []
    for k in range(20000):
        for channel in ("current", "position", "estimate"):
            for kind, j, _got in seq.offer(channel, k, k):
                if kind == COMPUTE:
                    seq.store(j, j)
        sizes.append(sum(len(buf) for buf in seq.inputs.values()))
    assert seq.next == 20000 and not seq.joined_late
    assert max(sizes) <= len(lags) * (seq.keep + 2)
    assert min(seq.inputs["position"]) == 20000 - seq.keep
    # A resend of a step still in the window is answered from the outputs kept.
    assert seq.offer("position", 19999, 19999) == [(REPUBLISH, 19999, None)]


def test_a_late_joiner_keeps_the_inputs_it_may_go_back_to() -> None:
    seq = Sequencer({"position": 0, "current": 0})
    for k in range(100, 400):
        for channel in ("current", "position"):
            for kind, j, _got in seq.offer(channel, k, k):
                if kind == COMPUTE:
                    seq.store(j, j)
    assert seq.joined_late and seq.start == 100
    # Everything since start - keep is kept: a step before 100 may still complete.
    assert min(seq.inputs["position"]) == 100 and len(seq.inputs["position"]) == 300
    seq.offer("current", 99, "i99")
    acts = seq.offer("position", 99, "y99")
    assert [(a[0], a[1]) for a in acts][:2] == [(RESET, 99), (COMPUTE, 99)]
    assert len(acts) == 1 + 301  # steps 99..399 recomputed from the inputs kept


def test_sequencer_refuses_negative_lags() -> None:
    with pytest.raises(ValueError, match="negative"):
        Sequencer({"a": -1})


def _fingerprint(w: World) -> tuple:
    return (
        tuple(w.x),
        tuple(w.u),
        w.stepper.k,
        tuple((n.seq.next, tuple(sorted(n.seq.outputs.items()))) for n in w.nodes.values()),
    )


def test_every_delivery_order_of_the_first_steps_equals_simulate(values) -> None:
    """Exhaustive over every order in which the in-flight messages of the first three
    steps can be delivered. Two orders that deliver the same set of messages must leave
    the whole graph in the same state (checked, then explored once): by induction every
    order gives the simulator's positions and commands."""
    steps = 3
    x_ref, u_ref = reference(values, steps)
    seen: dict[frozenset, tuple] = {}
    orders_checked = 0

    def explore(w: World, delivered: frozenset) -> None:
        nonlocal orders_checked
        orders_checked += 1
        fp = _fingerprint(w)
        if delivered in seen:
            assert seen[delivered] == fp, f"order-dependent state after {sorted(delivered)}"
            return
        seen[delivered] = fp
        if w.done:
            assert w.x == x_ref and w.u == u_ref
            return
        assert w.inflight, f"deadlock after delivering {sorted(delivered)}"
        for i in w.heads():
            m = w.inflight[i]
            branch = copy.deepcopy(w)
            branch.deliver(i)
            explore(branch, delivered | {m[:3]})

    explore(World(values, steps), frozenset())
    assert len(seen) > 100 and orders_checked > len(seen)  # many orders met the same sets


@pytest.mark.parametrize("seed", range(20))
def test_random_order_loss_and_duplicates_equal_simulate(values, seed: int) -> None:
    steps = 300
    x_ref, u_ref = reference(values, steps)
    w = run_random(values, steps, random.Random(seed), drop=0.05, dup=0.05)
    assert w.x == x_ref and w.u == u_ref
    assert w.stepper.resends > 0  # losses happened and were recovered


def test_every_single_loss_on_every_link_at_start_up_and_mid_run(values) -> None:
    """Drop exactly the n-th message of the run, for every n over the first 12 steps'
    traffic (every link, start-up included): the run completes and equals simulate()."""
    steps = 14
    x_ref, u_ref = reference(values, steps)
    total = 7 * 12  # messages per step (2 state/current fan-outs ... ) times steps
    for n in range(total):
        w = World(values, steps)
        count = 0
        while not w.done:
            if not w.inflight:
                w.timeout()
                continue
            if count == n:
                w.inflight.pop(0)
            else:
                w.deliver(0)
            count += 1
            assert count < 10_000, f"stuck at step {w.stepper.k} dropping message {n}"
        assert w.x == x_ref and w.u == u_ref, f"dropping message {n}"


def test_delays_of_any_length(values) -> None:
    """Links held up for up to 500 deliveries (a stalled reader), while the others and
    the plant's resends go on: the late messages arrive long after their step."""
    steps = 200
    x_ref, u_ref = reference(values, steps)
    rng = random.Random(7)
    w = World(values, steps)
    held: dict[tuple[str, str], int] = {}  # link -> delivery count it is held until
    events = 0
    while not w.done:
        events += 1
        assert events < 100_000, f"stuck at step {w.stepper.k}"
        free = [i for i in w.heads() if held.get(w.inflight[i][:2], 0) <= events]
        if not free:
            if not w.inflight:
                w.timeout()
            else:
                events = min(held[w.inflight[i][:2]] for i in w.heads())
            continue
        i = rng.choice(free)
        if rng.random() < 0.02:
            held[w.inflight[i][:2]] = events + rng.randrange(1, 500)
        else:
            w.deliver(i)
    assert w.x == x_ref and w.u == u_ref


@pytest.mark.parametrize("node", ["estimator", "controller"])
@pytest.mark.parametrize("seed", range(5))
def test_a_restarted_node_rejoins_and_the_run_completes(values, node: str, seed: int) -> None:
    steps = 400
    w = run_random(values, steps, random.Random(seed), drop=0.01, restart={150: node, 300: node})
    assert w.done and len(w.u) == steps
    assert all(math.isfinite(u) for u in w.u)
    assert w.nodes[node].seq.joined_late
