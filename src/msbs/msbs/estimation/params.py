"""Parameters of the disturbance estimator (paper Section 4, model page Sections 4, 5, 7)
and of the plausibility checks on its estimate (msbs.estimation.estimators, issue 22).

The plausibility defaults never engage on a fault-free run of either preset: over every
`msbs sim` scenario and controller (10 s, seeds 1-3) the largest |f_d_hat| is 0.94 N
(paper-sim, random load, dfcf) and 2.05 N in the deliberately unstable Fig. 8 case
(k_m = 105 V/N), against a bound of 4.5 N (paper-sim) or 15.5 N (rig); the fastest
change is 286 N/s (Fig. 8, k_m = 105), 632 N/s with the LESO unfiltered, 2262 N/s
with the TD's acceleration cutoff at 50 Hz, against 3000 N/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from msbs.params import CALIBRATION_PARAMS, MODEL_PARAMS, PLANT_PARAMS, ParamTable, spec

__all__ = ["ESTIMATORS", "ESTIMATOR_PARAMS", "EstimatorKind", "estimator_kind"]


@dataclass(frozen=True, slots=True)
class EstimatorKind:
    """One estimator the `estimator` parameter may name: the one list's entry.

    `factory` is its class as ``"module:Class"`` text (a subclass of
    msbs.estimation.estimators.Estimator, built from EstimatorSettings by
    `make_estimator`): text, because the classes' settings are made of this module's
    table, so it cannot import them. `tuning` names the specs of ESTIMATOR_PARAMS that
    tune it alone, `text` says in one line what it is (the parameter's description, the
    docs)."""

    name: str
    factory: str
    tuning: tuple[str, ...]
    text: str


# The one list of estimators: the `estimator` parameter's choices (and so `--set`, the
# nodes' parameter, the parameter files and docs/graph.md), make_estimator's classes.
# The first is the default. Adding one: CONTRIBUTING.md, "Adding an estimator or a
# controller".
ESTIMATORS: Final[tuple[EstimatorKind, ...]] = (
    EstimatorKind(
        "td",
        "msbs.estimation.estimators:TdEstimator",
        ("r0", "h", "h0_factor", "accel_cutoff"),
        "the paper's tracking differentiator chain (Eqs. 19-24)",
    ),
    EstimatorKind(
        "leso",
        "msbs.estimation.estimators:LesoEstimator",
        ("leso_bandwidth", "leso_filter_cutoff"),
        "Gao's LESO",
    ),
)


def estimator_kind(name: str) -> EstimatorKind:
    """The entry of ESTIMATORS called `name`; ValueError naming the allowed ones."""
    for kind in ESTIMATORS:
        if kind.name == name:
            return kind
    allowed = ", ".join(k.name for k in ESTIMATORS)
    raise ValueError(f"estimator={name!r} is unknown: allowed {allowed}")


ESTIMATOR_PARAMS = (
    ParamTable(
        (
            spec(
                "estimator",
                "",
                ESTIMATORS[0].name,
                None,
                None,
                "; ".join(f"{k.name}: {k.text}" for k in ESTIMATORS),
                tuple(k.name for k in ESTIMATORS),
            ),
            spec(
                "r0", "m/s^2", 2000.0, 1.0, 1e7, "TD speed factor r0 (acceleration bound of fhan)"
            ),
            spec("h", "s", 0.0005, 1e-5, 0.01, "TD integration step h (= T_s)"),
            spec("h0_factor", "", 1.0, 1.0, 100.0, "TD filter factor n0: h0 = n0 h (paper: 1)"),
            spec(
                "accel_cutoff",
                "Hz",
                5.0,
                0.1,
                5000.0,
                "low-pass cutoff on the TD acceleration (d x2_hat / dt, Eq. 21)",
            ),
            spec("leso_bandwidth", "rad/s", 400.0, 1.0, 20000.0, "LESO observer bandwidth w_o"),
            spec(
                "leso_filter_cutoff",
                "Hz",
                0.0,
                0.0,
                5000.0,
                "cutoff of the two first-order low-passes on the LESO estimate (0 = off)",
            ),
            # A disturbance the coils cannot meet is one the loop cannot hold anyway; twice
            # the largest coil force leaves room for the -m x'' term of a transient (a 1.5 N
            # random load on paper-sim gives 2.45 N estimates against 2.27 N of coil force).
            spec(
                "estimate_force_margin",
                "",
                2.0,
                1.0,
                100.0,
                "an estimate beyond this many times the largest force the coils can exert "
                "(max |g(x)| over the gap at i_max: 2.27 N paper-sim, 7.77 N rig) is "
                "implausible: marked invalid, counted, and the estimator re-initialised",
            ),
            # A bad sample inside the gap shows first as a jump: 10 mm of CCD glitch moves the
            # TD's estimate by ~2.2 N in one period (4400 N/s), 1 mm the filtered LESO's
            # by ~2.4 N; the presets' runs stay under 300 N/s.
            spec(
                "estimate_rate_limit",
                "N/s",
                3000.0,
                1.0,
                1e7,
                "an estimate changing faster than this from the previous one is "
                "implausible: marked invalid, counted, and the estimator re-initialised "
                "(raise it for a faster estimator: accel_cutoff 50 Hz reaches 2300 N/s)",
            ),
            # A longer gap leaves a state the rod has moved away from (the controller has been
            # giving 0 V for most of it): riding through 50 ms of silence gave valid
            # estimates 1-3.4 N off a 0.3 N square load (0.3-0.45 N is the estimators' own
            # lag at its edges); re-initialised, within 0.005 N of an estimator that lost no
            # sample. 40 periods: the default stale_timeout, when the controller gives up on
            # the stream.
            spec(
                "estimate_max_gap",
                "s",
                0.02,
                0.0005,
                10.0,
                "the longest gap in valid samples (missed or invalid) the estimator's state "
                "rides through; after a longer one it is re-initialised, counted",
            ),
            # The TD's 5 Hz acceleration filter settles in ~0.1 s from a moving rod: after a
            # 200 ms gap its valid estimates were up to 0.29 N (rig; paper-sim 0.17 N) off
            # an estimator that lost no sample with a 50 ms window, 0.061 N (0.034 N) with
            # 0.1 s. The LESO needs 20 ms (the `leso` controller mode sets that).
            spec(
                "estimate_window",
                "s",
                0.1,
                0.0005,
                10.0,
                "the estimator's re-convergence window: after a re-initialisation (a gap, "
                "an implausible estimate) its estimate stays invalid for this long",
            ),
        )
    )
    + PLANT_PARAMS.subset(("control_period", "i_max"))
    + MODEL_PARAMS
    + CALIBRATION_PARAMS
)
