"""Parameters of the balance: output rate, anti-alias filter, full scale (docs/balance.md,
"The `balance` node")."""

from __future__ import annotations

from msbs.params import CALIBRATION_PARAMS, MODEL_PARAMS, PLANT_PARAMS, ParamTable, spec

BALANCE_PARAMS = (
    ParamTable(
        (
            spec(
                "method",
                "",
                "inverse",
                None,
                None,
                "inverse: f = F_em_hat - m x'' with both terms through the one linear-phase "
                "anti-alias FIR (x'' its second difference of the estimator's position), so the "
                "reading has no lag but the stamped filter delay; estimate: the estimator's own "
                "f_d_hat through the same FIR (carries the estimator's lag)",
                ("inverse", "estimate"),
            ),
            spec(
                "output_rate",
                "Hz",
                200.0,
                1.0,
                2000.0,
                "rate of /msbs/balance/wrench; the control rate divided by a whole number",
            ),
            spec(
                "bandwidth",
                "Hz",
                80.0,
                0.1,
                1000.0,
                "pass-band edge of the anti-alias low-pass (flat to within the stop-band ripple "
                "below it); must lie below half the output rate",
            ),
            spec(
                "stopband_db",
                "dB",
                60.0,
                20.0,
                120.0,
                "anti-alias attenuation from half the output rate up (nothing aliases above it)",
            ),
            spec(
                "full_scale",
                "N",
                0.4,
                1e-3,
                100.0,
                "balance full scale: the quality figures are given as a fraction of it",
            ),
            spec(
                "max_bridge",
                "s",
                0.005,
                0.0,
                0.1,
                "longest run of lost samples bridged by linear interpolation (below 100 Hz its "
                "error is under (w T)^2 / 8 = 0.3 % of the signal at 5 ms); a longer gap "
                "withholds every reading whose filter span holds it",
            ),
            spec(
                "niceness",
                "",
                10,
                0,
                19,
                "nice value of the balance's process: below the loop's processes, so a loaded "
                "machine gives the loop the CPU first (the balance never takes thread_priority)",
            ),
        )
    )
    + PLANT_PARAMS.subset(("control_period",))
    + MODEL_PARAMS
    + CALIBRATION_PARAMS
)
