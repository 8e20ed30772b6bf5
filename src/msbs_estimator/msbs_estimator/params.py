"""Parameters of the disturbance estimator (paper Section 4, model page Sections 4, 5, 7)."""

from __future__ import annotations

from msbs_core.params import CALIBRATION_PARAMS, MODEL_PARAMS, PLANT_PARAMS, ParamTable, spec

ESTIMATOR_PARAMS = (
    ParamTable(
        (
            spec(
                "estimator",
                "",
                "td",
                None,
                None,
                "td: the paper's tracking differentiator chain (Eqs. 19-24); leso: Gao's LESO",
                ("td", "leso"),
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
        )
    )
    + PLANT_PARAMS.subset(("control_period",))
    + MODEL_PARAMS
    + CALIBRATION_PARAMS
)
