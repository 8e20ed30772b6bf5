"""The figure of a 6-DOF run (msbs_report.report_dof6, docs/model-6dof.md Section 19),
drawn headless as msbs_report.plots draws the one-axis runs: a panel per axis (x, y, z
deviation from the target [mm]; pitch, yaw deviation and the free roll [mrad]) with each
axis's load and estimate where it has one, then the ten coil voltages; the first second
(start-up, not in the metrics) shaded, a grid on every panel, legends outside the axes.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from msbs.analysis.metrics import SETTLE_S
from msbs.sixdof.control_params import SIXDOF_ESTIMATE_AXES
from msbs.sixdof.controller import AXES
from msbs.sixdof.simulator import SixDofResult
from msbs_report.plots import TRUTH_STYLE

__all__ = ["figure_dof6", "replay_figure_dof6", "result_figure_dof6"]

_UNITS = ("mm", "mm", "mm", "mrad", "mrad")
_LOAD_UNITS = ("N", "N", "N", "N m", "N m")


def _axis_panel(a: plt.Axes, res: SixDofResult, j: int, estimated: bool) -> None:
    """Axis j's deviation (x1e3), and on a twin scale its load and estimate."""
    name = AXES[j]
    dev = (res.pose[:, j] - res.targets[j]) * 1e3
    a.plot(res.t, dev, lw=0.8, label=f"{name} - target")
    a.set_ylabel(f"{name} [{_UNITS[j]}]")
    if np.any(res.loads[:, j]) or estimated:
        b = a.twinx()
        b.plot(res.t, res.loads[:, j], label="load (truth)", **TRUTH_STYLE)
        if estimated:
            b.plot(res.t, res.estimates[:, j], lw=0.7, color="C3", label="estimate")
        b.set_ylabel(f"load [{_LOAD_UNITS[j]}]", fontsize=8)
        b.legend(loc="upper left", bbox_to_anchor=(1.08, 0.45), fontsize=7, borderaxespad=0.0)


def figure_dof6(res: SixDofResult, estimated: np.ndarray, path: Path, title: str) -> Path:
    """Every axis and the ten coil voltages of `res` (a SixDofResult), saved at `path`;
    `estimated`: the axes the estimator estimated (bool per axis)."""
    fig, ax = plt.subplots(7, 1, figsize=(10, 14), sharex=True)
    for j in range(len(AXES)):
        _axis_panel(ax[j], res, j, bool(estimated[j]))
    ax[5].plot(res.t, res.roll * 1e3, lw=0.8, label="roll (free)")
    ax[5].set_ylabel("roll [mrad]")
    for c in range(res.voltages.shape[1]):
        ax[6].plot(res.t, res.voltages[:, c], lw=0.6, label=f"coil {c}")
    ax[6].set_ylabel("coil voltage [V]")
    ax[6].set_xlabel("time k T_s [s]")
    ax[0].set_title(title, fontsize=10)
    end = float(res.t[-1]) if res.t.size else 0.0
    for a in ax:
        a.axvspan(0.0, min(SETTLE_S, end), color="0.92", zorder=0)
        a.grid(True, lw=0.3)
        a.legend(loc="upper left", bbox_to_anchor=(1.08, 1.0), fontsize=7, borderaxespad=0.0)
    ax[0].text(
        0.01,
        0.02,
        f"t < {SETTLE_S:g} s: start-up, not in the metrics",
        transform=ax[0].transAxes,
        fontsize=7,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def replay_figure_dof6(
    replayed: dict[str, np.ndarray], recorded: dict[str, np.ndarray], dt: float, path: Path
) -> Path:
    """The ten coil voltages recorded (grey) and replayed, and replayed - recorded of
    every compared output (msbs_report.replay_dof6.COMPARED), saved at `path`."""
    u_rep, u_rec = replayed["voltage_V"], recorded["voltage_V"]
    t = np.arange(len(u_rec)) * dt
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
    a1.plot(t, u_rec, color="0.6", lw=1.6)
    a1.plot(t, u_rep, lw=0.6)
    a1.set_ylabel("coil voltages [V]\n(grey: recorded)")
    for name, rep in replayed.items():
        a2.plot(t, np.abs(rep - recorded[name]).max(axis=1), lw=0.7, label=name)
    a2.set_ylabel("|replayed - recorded|, largest of the row")
    a2.set_xlabel("time k T_s [s]")
    for a in (a1, a2):
        a.grid(True, lw=0.3)
    a2.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def result_figure_dof6(res: SixDofResult, path: Path, title: str) -> Path:
    """figure_dof6 of an offline run (simulate_6dof's SixDofResult, no bag): the axes
    estimated are the ones the run's estimate_axes gives the estimator (SixDofEstimator's
    chains, what the graph's estimator records as `estimated`)."""
    axes = SIXDOF_ESTIMATE_AXES[str(res.settings["estimate_axes"])]
    estimated = np.array([a in axes for a in range(len(AXES))], dtype=bool)
    return figure_dof6(res, estimated, path, title)
