"""Parameters of the double-loop controller and the DFCF (paper Sections 3 and 5).

Gains of the `paper-sim` preset are tuned so that the PID baseline reproduces Fig. 4
(see docs/model.md, "The gains"); the `rig` preset scales them to the rig's coil and mass.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Final

from msbs.params import MODEL_PARAMS, PLANT_PARAMS, ParamTable, spec

CONTROLLER_PARAMS = (
    ParamTable(
        (
            spec("target", "m", {"paper-sim": 0.12, "rig": 0.156}, 0.0, 5.0, "target position r"),
            spec(
                "k_p",
                "A/m",
                {"paper-sim": 500.0, "rig": 530.0},
                0.0,
                1e5,
                "position-loop proportional gain",
            ),
            spec(
                "k_i",
                "A/(m s)",
                {"paper-sim": 150.0, "rig": 50.0},
                0.0,
                1e6,
                "position-loop integral gain",
            ),
            spec(
                "k_d",
                "A s/m",
                {"paper-sim": 50.0, "rig": 29.0},
                0.0,
                1e4,
                "position-loop derivative gain (on the measured velocity)",
            ),
            spec("k_c", "V/A", {"paper-sim": 4.5, "rig": 1.0}, 0.0, 1e3, "current-loop gain"),
            spec("r_hat", "ohm", 0.5, 0.0, 100.0, "coil resistance fed forward (0 = off)"),
            spec("d_cutoff", "Hz", 100.0, 1.0, 5000.0, "low-pass cutoff of the velocity estimate"),
            spec("i_ref_limit", "A", 50.0, 0.1, 500.0, "current reference limit"),
            # Default: the paper's DFCF, what the node `dfcf_controller` is named for; the PID
            # baseline is `none` (msbs run --controller pid passes it explicitly).
            spec(
                "compensation",
                "",
                "voltage",
                None,
                None,
                "disturbance compensation: none (PID), voltage (paper Eq. 25), current (i_ref)",
                ("none", "voltage", "current"),
            ),
            spec(
                "k_m",
                "V/N",
                {"paper-sim": 90.0, "rig": 22.0},
                0.0,
                1000.0,
                "DFCF gain of Eq. 25: u = u_PID - k_m f_d_hat",
            ),
            spec(
                "k_m_current",
                "",
                1.0,
                0.0,
                2.0,
                "current-domain gain: i_ref += k_m_current f_d_hat / g(y); 1 = full cancellation",
            ),
            # The controller's own bound on the compensation term, whatever the estimator
            # checked (issue 22): a term beyond it is not applied (0 that cycle, flagged on the
            # Command, counted). The presets' runs peak at 84 V (paper-sim random load, seed
            # 3) and 215 V in the deliberately unstable Fig. 8 case (k_m = 105 V/N), 17 A in
            # current mode; the faults of issue 22 asked -914 V, -2232 V and 9e7 V.
            spec(
                "compensation_limit",
                "V",
                500.0,
                1.0,
                1e5,
                "voltage mode: a compensation |k_m f_d_hat| beyond this is refused (0 V of "
                "compensation that cycle, counted); 4.5 times the 110 V supply",
            ),
            spec(
                "compensation_current_limit",
                "A",
                100.0,
                0.1,
                1e5,
                "current mode: a compensation |k_m_current f_d_hat / g(y)| beyond this is "
                "refused (0 A of compensation that cycle, counted); twice the 50 A coil limit",
            ),
            # Degrade, do not chop (issue 22): one invalid sample (a CCD dropout, a position
            # outside the gap) gave 0 V at once, a jolt to a suspended model, and a burst of
            # them a train of 0 V pulses. The last command is held instead for at most this
            # long, as the plant side holds a late command (command_hold, 25 ms); 20 ms is
            # the controller's stale_timeout too. 0 restores the old behaviour.
            spec(
                "input_hold",
                "s",
                0.02,
                0.0,
                0.1,
                "an invalid position or current sample is answered with the last command, "
                "held (degraded, counted) for at most this long; past it, or at 0, the "
                "safe output (0 V)",
            ),
            # Identification (msbs identify): a small known signal added to the coil voltage.
            spec(
                "excitation",
                "",
                "none",
                None,
                None,
                "added to the coil voltage for identification: none, prbs (+-amplitude, a new "
                "random sign every excitation_hold) or chirp (0.1 Hz to excitation_f1 over "
                "excitation_sweep, repeated)",
                ("none", "prbs", "chirp"),
            ),
            spec("excitation_amplitude", "V", 5.0, 0.0, 100.0, "excitation amplitude"),
            spec("excitation_hold", "s", 0.005, 1e-4, 10.0, "PRBS bit time"),
            spec("excitation_f1", "Hz", 50.0, 0.2, 1000.0, "chirp end frequency"),
            spec("excitation_sweep", "s", 5.0, 0.1, 1e4, "chirp sweep time"),
            spec("excitation_seed", "", 11, 0, 2**31 - 1, "seed of the PRBS"),
        )
    )
    + PLANT_PARAMS.subset(("control_period", "u_max"))
    + MODEL_PARAMS
)


@dataclass(frozen=True, slots=True)
class ControllerMode:
    """One `--controller NAME` (msbs sim, msbs run, msbs replay, ...): the one list's entry.

    `values` are the parameters choosing it sets (the estimator, the compensation mode and
    their tuning; a value may be per preset), `text` says in one line what it is (the
    commands' help and their "what ran" header), `offline` marks a mode only the offline
    loop can run (the oracle sees the true disturbance: no node has it)."""

    name: str
    values: Mapping[str, object]
    text: str
    offline: bool = False


# What `--controller NAME` means (msbs sim, msbs run): estimator and compensation mode.
# `leso` is the beyond-the-paper design: the LESO, current-domain compensation and a
# current loop at about 100 Hz (k_c / L ~ 600 rad/s) so the compensation is not held up
# by the paper's slow 15 Hz current loop, and the estimate low-passed (two first-order
# stages; 150 Hz, rig 100 Hz) so the fast current loop does not turn the observer's
# noise into voltage chatter (paper-sim square load, noise on: 32.7 -> 8.5 V rms for
# 1.13 -> 1.44 mm swing; rig step: 8.0 -> 1.6 V rms for 0.26 -> 0.38 mm; docs/results.md, "LESO:
# rejection against effort"). Values may be per preset.
_LESO: dict[str, object] = {
    "estimator": "leso",
    "compensation": "current",
    "leso_bandwidth": 1000.0,
    "leso_filter_cutoff": {"paper-sim": 150.0, "rig": 100.0},
    "k_c": {"paper-sim": 30.0, "rig": 6.0},
    # The LESO re-converges within 20 ms of a re-initialisation (first valid estimates
    # after 25-200 ms sensor gaps within 0.30 N of a 0.3 N load on both presets); the
    # TD's 0.1 s window would hold the compensation off five times longer.
    "estimate_window": 0.02,
}
ORACLE: Final = "oracle"

# The one list of controllers, in the order the commands offer them: every `--controller`
# choice, its values and its text come from here (CONTROLLER_MODES, the simulator's
# SIM_CONTROLLERS, msbs_report.choices). Adding one: CONTRIBUTING.md, "Adding an
# estimator or a controller".
CONTROLLERS: Final[tuple[ControllerMode, ...]] = (
    ControllerMode(
        "pid",
        {"estimator": "td", "compensation": "none"},
        "double-loop PID only (paper Eq. 16); the TD estimator runs, unused",
    ),
    ControllerMode(
        "dfcf",
        {"estimator": "td", "compensation": "voltage"},
        "PID + the paper's TD estimate fed to the voltage, u -= k_m f_d_hat (Eq. 25)",
    ),
    # 0.9 of full cancellation, as the paper's k_m = 90 V/N is of k_c / |g| = 99 V/N: with
    # the TD's 5 Hz acceleration filter, full cancellation sits on the Fig. 8 threshold.
    ControllerMode(
        "dfcf-current",
        {"estimator": "td", "compensation": "current", "k_m_current": 0.9},
        "PID + the TD estimate fed to the current reference at 0.9 of full cancellation",
    ),
    ControllerMode(
        "leso",
        _LESO,
        "beyond the paper: LESO estimate (w_o 1000 rad/s, low-passed at 150 Hz, rig "
        "100 Hz) fed to the current reference, current loop ~100 Hz",
    ),
    # msbs.control.oracle: the perfect estimate in front of the leso controller, at full
    # cancellation.
    ControllerMode(
        ORACLE,
        {**_LESO, "compensation": "current", "k_m_current": 1.0},
        "offline bound: the true disturbance of the sample before, in the leso controller",
        offline=True,
    ),
)

# The modes the ROS graph runs (msbs run, msbs replay): every one but the offline ones.
CONTROLLER_MODES: dict[str, dict[str, object]] = {
    m.name: dict(m.values) for m in CONTROLLERS if not m.offline
}
