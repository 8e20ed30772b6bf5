"""Parameters of the 6-DOF controller (docs/model-6dof.md, Sections 11-12).

The x axis keeps the one-axis loop's parameters with their meaning (CONTROLLER_PARAMS:
target, k_p, k_i, k_d in A/m-based units of the x pair's current, k_c and r_hat of the x
coils' current loop, k_m of Eq. 25, ...; ESTIMATOR_PARAMS: the TD's r0, h, h0_factor,
accel_cutoff and the plausibility checks). The other four axes and the lateral coils have
their own, below.

Design of the defaults (docs Section 11): the field's passive stiffness at hover is zero on
every axis but the x-pitch pair (stage 1: dF_x/dpitch = dtau_p/dx = -0.045 N/rad), so each
axis is a double integrator behind its coils' current loop. y and z (and pitch, yaw) get a
PID placing a mode near omega = 40 rad/s with damping 0.8 and the integral corner
omega / 8: k_p = M omega^2, k_d = 2 zeta omega M, k_i = M omega^3 / 8, with M the mass
(0.071 kg paper-sim, 0.078 kg rig) or the transverse inertia J_t (5.5e-5 and 6.0e-5 kg m^2).
That is twice the x axis's 18 rad/s (k_p |g| = 22.7 N/m on 0.071 kg): the lateral coils'
current loop is fast (k_c / L = 1.5 V/A / 2.7 mH ~ 550 rad/s against the x coils' 94 rad/s),
and C1's 5 um and 50 urad noise costs under 1 V rms of coil voltage at these gains.
"""

from __future__ import annotations

from msbs.params import ParamTable, spec

__all__ = ["ALLOCATION_PARAMS", "AXIS_PARAMS", "SIXDOF_CONTROL_PARAMS", "SIXDOF_ESTIMATE_AXES"]

# Which axes have a disturbance estimate (msbs.sixdof.estimation): "x" is the
# paper's x-axis TD alone; "all" adds a TD chain on y, z, pitch and yaw.
SIXDOF_ESTIMATE_AXES: dict[str, tuple[int, ...]] = {"x": (0,), "all": (0, 1, 2, 3, 4)}


AXIS_PARAMS = ParamTable(
    (
        spec("target_y", "m", 0.0, -0.01, 0.01, "target y of the rod's centre"),
        spec("target_z", "m", 0.0, -0.01, 0.01, "target z of the rod's centre"),
        spec("target_pitch", "rad", 0.0, -0.05, 0.05, "target pitch (positive: head down)"),
        spec("target_yaw", "rad", 0.0, -0.05, 0.05, "target yaw"),
        spec(
            "lateral_k_p",
            "N/m",
            {"paper-sim": 114.0, "rig": 125.0},
            0.0,
            1e5,
            "y and z position loops: proportional gain (force demand per metre)",
        ),
        spec(
            "lateral_k_i",
            "N/(m s)",
            {"paper-sim": 568.0, "rig": 624.0},
            0.0,
            1e7,
            "y and z position loops: integral gain",
        ),
        spec(
            "lateral_k_d",
            "N s/m",
            {"paper-sim": 4.54, "rig": 4.99},
            0.0,
            1e4,
            "y and z position loops: derivative gain (on the low-passed measured velocity)",
        ),
        spec(
            "angle_k_p",
            "N m/rad",
            {"paper-sim": 0.088, "rig": 0.0966},
            0.0,
            1e3,
            "pitch and yaw loops: proportional gain (torque demand per radian)",
        ),
        spec(
            "angle_k_i",
            "N m/(rad s)",
            {"paper-sim": 0.44, "rig": 0.483},
            0.0,
            1e5,
            "pitch and yaw: integral",
        ),
        spec(
            "angle_k_d",
            "N m s/rad",
            {"paper-sim": 0.00352, "rig": 0.00387},
            0.0,
            10.0,
            "pitch and yaw: derivative gain (on the low-passed measured rate)",
        ),
        spec(
            "lateral_k_c",
            "V/A",
            1.5,
            0.0,
            1e3,
            "current-loop gain of coils 1-8: u = lateral_k_c (I_ref - I) + lateral_r_hat I "
            "(~550 rad/s on their 2.7 mH)",
        ),
        spec(
            "lateral_r_hat",
            "ohm",
            {"paper-sim": 0.075, "rig": 0.231},
            0.0,
            100.0,
            "resistance of coils 1-8 fed forward (0 = off)",
        ),
        # Measured (docs Section 13, paper-sim): "all" at 0.5 halves the swing of the 0.05 N
        # y step (387 -> 185 um) and of the 1 mN m pitch step (10.0 -> 4.7 mrad), for 2-9 um
        # more hover noise on y and z and four more TD chains (~8 us of the loop's ~60 us per
        # cycle); the TD's 5 Hz filter makes estimate_gain 0.9 unstable on those axes (the
        # whole-loop check refuses it), 0.5 leaves margin. The default keeps the paper's
        # structure: the estimate on x, where the DFCF uses it.
        spec(
            "estimate_axes",
            "",
            "x",
            None,
            None,
            "axes with a disturbance estimate: x (the paper's TD on x alone) or all (a TD "
            "chain on every axis, its estimate fed to the demand with estimate_gain)",
            tuple(SIXDOF_ESTIMATE_AXES),
        ),
        spec(
            "estimate_gain",
            "",
            0.5,
            0.0,
            1.5,
            "y, z, pitch, yaw (estimate_axes=all): the demand adds estimate_gain times the "
            "estimated load (1 = full cancellation; x uses the DFCF's k_m)",
        ),
    )
)

ALLOCATION_PARAMS = ParamTable(
    (
        # Why x coils first: the x axis's DFCF is tuned for the x coils' slow current loop
        # (k_m = 90 V/N is 0.9 of k_c / |g|); with equal weights the minimum-norm currents
        # put 17 % of F_x on the lateral coils (their symmetric pairs push along x), whose
        # 550 rad/s loop would change the x axis's dynamics and its Fig. 8 threshold.
        spec(
            "allocation_lateral_weight",
            "",
            100.0,
            1e-3,
            1e6,
            "cost of a lateral coil's ampere squared against an x coil's in the allocation's "
            "weighted minimum norm: 100 leaves 99.8 % of F_x to coils 0 and 9 at hover",
        ),
        spec(
            "allocation_tolerance",
            "N",
            1e-6,
            0.0,
            1.0,
            "a demand is unmet when the allocated wrench misses it by more than this (force, "
            "or torque / (l1/2)), after the current and voltage bounds",
        ),
    )
)

SIXDOF_CONTROL_PARAMS = AXIS_PARAMS + ALLOCATION_PARAMS
