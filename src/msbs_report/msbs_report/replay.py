"""Replay of a recorded run: the bag's CCD positions and coil currents into a chosen
estimator and controller (the pure cores, no ROS), with what they would have commanded
set against what was recorded.

The timing is the loop's one definition, the digital half of a period
(msbs.loop.step.Controls, as `msbs sim` and the lockstep graph run it): at sample k the
controller takes y(k), I(k) and the estimate computed from the sample before, then the
estimator takes sample k. A lockstep bag replayed through the estimator and controller
it was recorded with therefore gives the recorded estimates and commands bit for bit; a
real-time bag differs where the live controller took an older estimate or current (it
never waits), and the report says by how much. A step without a recorded current takes
the last earlier one, as the real-time nodes do.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import msbs_bag as bag
from msbs.control.dfcf import ControllerSettings, DfcfController
from msbs.control.params import CONTROLLER_MODES, CONTROLLER_PARAMS
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.loop.simulator import settings
from msbs.loop.step import Controls
from msbs.params import PRESETS, ParamError
from msbs_report.report import COMMAND, ESTIMATE, STATE

POSITION = "/msbs/ccd/position"
CURRENT = "/msbs/coil/current"
MODE_NAMES = {0: "none", 1: "voltage", 2: "current"}  # CoilCommand.MODE_*


@dataclass
class Recorded:
    """The bag's inputs by step (one row per recorded CCD sample, resends dropped) and
    its recorded outputs at those steps (NaN where the bag has none)."""

    path: Path
    k: np.ndarray
    y: np.ndarray
    y_ok: np.ndarray
    current: np.ndarray
    i_ok: np.ndarray
    current_held: int  # steps without their own current sample (the last one was used)
    voltage: np.ndarray
    current_reference: np.ndarray
    estimate: np.ndarray
    f_d: np.ndarray  # the true disturbance, from the plant state (NaN on a rig bag)
    target: float | None
    estimator: str | None
    mode: str | None
    log_time_s: np.ndarray  # when the recorder wrote each CCD sample


def _first(k: np.ndarray) -> np.ndarray:
    """Index of the first message of each step, in step order (lockstep resends repeat)."""
    _, idx = np.unique(k, return_index=True)
    return idx


def _at(steps: np.ndarray, k: np.ndarray, v: np.ndarray) -> np.ndarray:
    idx = _first(k)
    pos = np.searchsorted(k[idx], steps)
    pos = np.clip(pos, 0, max(len(idx) - 1, 0))
    out = np.full(len(steps), np.nan)
    if len(idx):
        hit = k[idx][pos] == steps
        out[hit] = v[idx][pos][hit]
    return out


def load(path: str | Path) -> Recorded:
    """Read the inputs and recorded outputs of a bag (msbs run --bag or the recorder)."""
    path = Path(path)
    series = bag.read_series(path, topics=None)
    for topic, what in ((POSITION, "CCD positions"), (CURRENT, "coil currents")):
        if topic not in series or len(series[topic]["sample_index"]) == 0:
            raise bag.BagReadError(f"bag {path}: no {what} ({topic}), nothing to replay")
    pos = series[POSITION]
    idx = _first(pos["sample_index"])
    k = pos["sample_index"][idx].astype(np.int64)
    cur = series[CURRENT]
    ck = cur["sample_index"].astype(np.int64)
    cidx = _first(ck)
    ck_u, cv, cok = ck[cidx], cur["current"][cidx], cur["valid"][cidx]
    # The current of each step, or the last earlier one (the live nodes' freshest).
    j = np.searchsorted(ck_u, k, side="right") - 1
    have = j >= 0
    jj = np.clip(j, 0, None)
    current = np.where(have, cv[jj], np.nan)
    i_ok = have & np.where(have, cok[jj], False)
    held = int(np.sum(have & (ck_u[jj] != k)) + np.sum(~have))
    nan = np.full(len(k), np.nan)
    voltage, i_ref, estimate, f_d = nan.copy(), nan.copy(), nan.copy(), nan.copy()
    target = estimator = mode = None
    if COMMAND in series and len(series[COMMAND]["sample_index"]):
        cmd = series[COMMAND]
        ks = cmd["sample_index"].astype(np.int64)
        voltage = _at(k, ks, cmd["voltage"])
        i_ref = _at(k, ks, cmd["current_reference"])
        ok = ~cmd["safe_output"]
        if np.any(ok):
            target = float(cmd["target"][ok][0])
            mode = MODE_NAMES.get(int(cmd["compensation_mode"][ok][0]))
    if ESTIMATE in series and len(series[ESTIMATE]["sample_index"]):
        est = series[ESTIMATE]
        estimate = _at(k, est["sample_index"].astype(np.int64), est["disturbance_estimate"])
        estimator = str(est["estimator"][0])
    if STATE in series and len(series[STATE]["step"]):
        st = series[STATE]
        f_d = _at(k, st["step"].astype(np.int64), st["disturbance"])
    return Recorded(
        path,
        k,
        pos["position"][idx],
        pos["valid"][idx].astype(bool),
        current,
        i_ok.astype(bool),
        held,
        voltage,
        i_ref,
        estimate,
        f_d,
        target,
        estimator,
        mode,
        pos["log_time_ns"][idx] * 1e-9,
    )


def infer_controller(rec: Recorded) -> str | None:
    """The `--controller` name whose estimator and compensation mode the bag shows."""
    for name, mode in CONTROLLER_MODES.items():
        if mode["estimator"] == rec.estimator and mode["compensation"] == rec.mode:
            return name
    return None


def infer_preset(rec: Recorded) -> str | None:
    """The preset whose target is the bag's (each preset has its own)."""
    hits = [
        p
        for p in PRESETS
        if rec.target is not None and CONTROLLER_PARAMS["target"].default_for(p) == rec.target
    ]
    return hits[0] if len(hits) == 1 else None


@dataclass
class Replayed:
    """The replayed controller's and estimator's outputs at each recorded step."""

    settings: dict[str, object]
    voltage: np.ndarray
    current_reference: np.ndarray
    estimate: np.ndarray
    status: np.ndarray
    notes: list[str] = field(default_factory=list)


def replay(rec: Recorded, values: Mapping[str, object]) -> Replayed:
    """Run the estimator and controller of `values` over the recorded samples: the
    `Controls` half of the loop's period, one recorded sample each."""
    controls = Controls(
        make_estimator(EstimatorSettings.from_values(values)),
        DfcfController(ControllerSettings.from_values(values)),
    )
    n = len(rec.k)
    u, i_ref, f_out = np.empty(n), np.empty(n), np.empty(n)
    status = np.empty(n, dtype=np.int64)
    for j in range(n):
        c = controls.update(
            float(rec.y[j]), float(rec.current[j]), bool(rec.y_ok[j]), bool(rec.i_ok[j])
        )
        u[j], i_ref[j], status[j] = c.voltage, c.current_reference, c.status
        f_out[j] = controls.f_hat
    return Replayed(dict(values), u, i_ref, f_out, status)


def replay_settings(
    rec: Recorded, preset: str | None, controller: str | None, overrides: Mapping[str, object]
) -> tuple[dict[str, object], list[str]]:
    """Settings for the replay, inferring what the caller left out from the bag; refuses
    a target that is not the bag's (the commands could not be compared)."""
    notes = []
    if controller is None:
        controller = infer_controller(rec)
        if controller is None:
            raise ParamError(
                f"bag {rec.path}: cannot tell its controller (estimator "
                f"{rec.estimator!r}, compensation {rec.mode!r}); pass --controller"
            )
        notes.append(
            f"controller {controller} (from the bag: estimator {rec.estimator}, "
            f"compensation {rec.mode})"
        )
    if preset is None:
        preset = infer_preset(rec)
        if preset is None:
            raise ParamError(
                f"bag {rec.path}: cannot tell its preset from the target "
                f"{rec.target!r} m; pass --preset"
            )
        notes.append(f"preset {preset} (from the bag's target {rec.target:g} m)")
    values = settings(preset, "none", controller, overrides)
    target = ControllerSettings.from_values(values).gains.target
    if rec.target is not None and not math.isclose(target, rec.target):
        raise ParamError(
            f"target={values['target']!r} m differs from the bag's "
            f"{rec.target!r} m: pass --preset or --set target="
        )
    return values, notes


def _diff(a: np.ndarray, b: np.ndarray) -> dict[str, object]:
    """Steps where both have a value, how many agree exactly, max and rms difference."""
    both = ~np.isnan(a) & ~np.isnan(b)
    d = np.abs(a[both] - b[both])
    return {
        "compared": int(both.sum()),
        "exact": int(np.sum(d == 0.0)),
        "max_abs_diff": float(d.max()) if d.size else None,
        "rms_diff": float(np.sqrt(np.mean(d * d))) if d.size else None,
    }


def agreement(a: Replayed, b: Replayed) -> dict[str, object]:
    """Two replays of the same samples (the nodes' against the cores'), output by output."""
    return {
        "voltage_V": _diff(a.voltage, b.voltage),
        "current_reference_A": _diff(a.current_reference, b.current_reference),
        "estimate_N": _diff(a.estimate, b.estimate),
    }


def gaps(rec: Recorded) -> list[str]:
    """What keeps a replay from matching the recording sample for sample, in words."""
    out = []
    missing = int(rec.k[-1] - rec.k[0] + 1 - len(rec.k))
    if missing:
        out.append(
            f"{missing} steps between {int(rec.k[0])} and {int(rec.k[-1])} have no "
            "CCD sample in the bag: the replay goes on from the next one"
        )
    if rec.k[0] > 0 and not np.all(np.isnan(rec.voltage)):
        out.append(
            f"the bag's CCD samples start at step {int(rec.k[0])}: the replayed "
            "filters start fresh there, the recorded ones had run since step 0"
        )
    if rec.current_held:
        out.append(
            f"{rec.current_held} steps have no coil current of their own: the last "
            "earlier one was used"
        )
    return out


def compare(rec: Recorded, out: Replayed) -> dict[str, object]:
    """Side-by-side figures: per output, steps compared, exact matches, max |diff|."""
    doc: dict[str, object] = {
        "voltage_V": _diff(out.voltage, rec.voltage),
        "current_reference_A": _diff(out.current_reference, rec.current_reference),
        "estimate_N": _diff(out.estimate, rec.estimate),
    }
    true = ~np.isnan(rec.f_d)
    for name, f in (("replayed", out.estimate), ("recorded", rec.estimate)):
        ok = true & ~np.isnan(f)
        if np.any(ok):
            e = f[ok] - rec.f_d[ok]
            doc[f"estimate_error_rms_N_{name}"] = float(np.sqrt(np.mean(e * e)))
    return doc
