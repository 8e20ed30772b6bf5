"""The 6-DOF model's numbers (issue 24, stage 1; docs/model-6dof.md Section 6): how closely
coils 0 and 9 reproduce the x-axis force law, how closely K agrees with finite differences
of the field energy, cond(K) over the working volume for both presets (and for nearby
lateral layouts, to show where the preset sits), the hover currents and per-axis authority,
and the CPU cost of one K(pose) and one plant step. Prints a table; writes
bench/results/sixdof_model.json.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable

import numpy as np
from common import write

from msbs.params import PRESETS
from msbs.plant.force import ForceLaw
from msbs.sixdof.coils import coil_set
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.pose import axis_from_angles
from msbs.sixdof.rigid_body import SixDofPlant
from msbs.sixdof.wrench import WrenchModel, layout_report, volume_poses

EX = np.array([1.0, 0.0, 0.0])


def force_law_agreement(s: SixDofSettings, wm: WrenchModel) -> float:
    law = ForceLaw(s.model)
    d = s.model.coil_distance
    worst = 0.0
    for x in np.linspace(0.0, d, 1001)[1:-1]:
        k = wm.matrix(np.array([x, 0.0, 0.0]), EX)
        worst = max(worst, abs(k[0, 0] + k[0, 9] - law.gain(x)) / abs(law.gain(x)))
    return worst


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * (axis @ v) * (1 - c)


def fd_agreement(wm: WrenchModel, poses: list[tuple[np.ndarray, np.ndarray]]) -> float:
    step, worst = 1e-6, 0.0
    for r, e in poses:
        k = wm.matrix(r, e)
        for c in range(10):
            cur = np.eye(10)[c]
            fd = np.empty(6)
            for j in range(3):
                dr = np.eye(3)[j] * step
                fd[j] = -(wm.energy(r + dr, e, cur) - wm.energy(r - dr, e, cur)) / (2 * step)
                u = np.eye(3)[j]
                fd[3 + j] = -(
                    wm.energy(r, rotate(e, u, step), cur) - wm.energy(r, rotate(e, u, -step), cur)
                ) / (2 * step)
            worst = max(worst, float(np.abs(fd - k[:, c]).max() / np.abs(k[:, c]).max()))
    return worst


def cpu_us(fn: Callable[[], object], n: int) -> float:
    """This thread's CPU time per call of `fn` [us]: the machine's other load aside."""
    t0 = time.thread_time()
    for _ in range(n):
        fn()
    return (time.thread_time() - t0) / n * 1e6


def main() -> None:
    print(f"load average (1 min) before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    out: dict[str, object] = {}
    rng = np.random.default_rng(11)
    for preset in PRESETS:
        s = SixDofSettings.from_table(preset)
        wm = WrenchModel(coil_set(s), s.model)
        xc = 0.5 * (s.head_coils_x + s.tail_coils_x)
        poses = [(np.array([xc, 0.0, 0.0]), EX)] + [
            (
                np.array([xc, 0.0, 0.0]) + rng.uniform(-1, 1, 3) * [0.02, 0.008, 0.008],
                axis_from_angles(*rng.uniform(-0.15, 0.15, 2)),
            )
            for _ in range(9)
        ]
        conds = np.array([wm.condition_number(r, e) for r, e in volume_poses(s, 5)])
        rep = layout_report(s)
        plant = SixDofPlant(s.with_values(x0=xc, gravity=0.0))
        row = {
            "force_law_worst_rel": force_law_agreement(s, wm),
            "fd_energy_worst_rel": fd_agreement(wm, poses),
            "cond_volume_poses": int(conds.size),
            "cond_min": float(conds.min()),
            "cond_median": float(np.median(conds)),
            "cond_max": float(conds.max()),
            "cond_hover": rep.condition_hover,
            "hover_current_max_A": rep.hover_current_max,
            "weight_N": rep.weight,
            "authority": dict(
                zip(
                    ("Fx_N", "Fy_N", "Fz_N", "tau_pitch_Nm", "tau_yaw_Nm"),
                    map(float, rep.authority),
                    strict=True,
                )
            ),
            "pose_jacobian_hover": wm.pose_jacobian(
                np.array([xc, 0.0, 0.0]), EX, rep.hover_currents
            ).tolist(),
            "matrix_cpu_us": cpu_us(
                lambda wm=wm, r=poses[1][0], e=poses[1][1]: wm.matrix(r, e), 2000
            ),
            "step_cpu_us": cpu_us(lambda p=plant: p.step(np.zeros(10)), 200),
        }
        out[preset] = row
        a = dict(zip(("F_x", "F_y", "F_z", "tau_p", "tau_y'"), rep.authority, strict=True))
        vol = (
            f"x +-{s.volume_axial * 1e3:g} mm, y, z +-{s.volume_lateral * 1e3:g} mm, "
            f"pitch, yaw +-{s.volume_angle * 1e3:g} mrad"
        )
        print(f"\n{preset}")
        print(
            "  coils 0+9 vs x-axis g(x), 999 points over the gap: "
            f"worst {row['force_law_worst_rel']:.1e}"
        )
        print(
            "  K vs finite differences of the energy, 10 poses x 10 coils: "
            f"worst {row['fd_energy_worst_rel']:.1e}"
        )
        print(
            f"  cond(K5, torque / (l1/2)) over {conds.size} poses ({vol}): min {conds.min():.2f}, "
            f"median {np.median(conds):.2f}, max {conds.max():.2f}; hover {rep.condition_hover:.2f}"
        )
        print(
            f"  hover: largest current {rep.hover_current_max:.2f} A "
            f"for the weight {rep.weight:.3f} N"
        )
        print(
            "  authority at hover (min-norm currents within the limits, N and N m): "
            + ", ".join(f"{k} {v:.3g}" for k, v in a.items())
        )
        jac = np.array(row["pose_jacobian_hover"])
        big = np.abs(jac) > 1e-6 * np.abs(jac).max()
        names = ("x", "y", "z", "pitch", "yaw")
        terms = [
            f"d{names[i]}/d{names[j]} {jac[i, j]:.3g}"
            for i, j in zip(*np.nonzero(big), strict=True)
        ]
        print("  d(wrench)/d(pose) at hover on the hover currents: " + (", ".join(terms) or "0"))
        print(
            f"  CPU: K(pose) {row['matrix_cpu_us']:.0f} us, plant step {row['step_cpu_us']:.0f} us"
        )
    # Nearby lateral layouts (paper-sim): where the preset sits.
    sweep = []
    print(
        "\npaper-sim lateral layouts: offset, radius -> cond max over 243 poses, hover current max"
    )
    for offset in (0.05, 0.06, 0.08, 0.10):
        for radius in (0.02, 0.03, 0.04):
            s = SixDofSettings.from_table(
                "paper-sim", {"lateral_offset": offset, "lateral_radius": radius}
            )
            rep = layout_report(s)
            sweep.append(
                {
                    "offset_m": offset,
                    "radius_m": radius,
                    "cond_max": rep.condition_max,
                    "hover_current_max_A": rep.hover_current_max,
                }
            )
            print(
                f"  {offset * 1e3:4.0f} mm, {radius * 1e3:3.0f} mm: "
                f"cond max {rep.condition_max:5.2f}, hover {rep.hover_current_max:5.2f} A"
            )
    out["lateral_sweep_paper_sim"] = sweep
    write("sixdof_model", out)


if __name__ == "__main__":
    main()
