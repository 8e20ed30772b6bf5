"""The paper-style figures, drawn headless (Agg) from runs; several runs overlay."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from msbs_bringup.report import Run  # noqa: E402


def position(runs: Sequence[Run], path: Path, title: str = "Position") -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for r in runs:
        ax.plot(r.t, r.x * 1e3, lw=1.0, label=r.name)
    ax.plot(runs[0].t, runs[0].target * 1e3, "k--", lw=0.8, label="target")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("x [mm]")
    ax.set_title(title)
    loaded = max(runs, key=lambda r: float(np.ptp(r.f_d)) if len(r.f_d) else 0.0)
    twin = ax.twinx()
    twin.plot(loaded.t, loaded.f_d, color="0.6", lw=0.7, label="disturbance")
    twin.set_ylabel("f_d [N]", color="0.4")
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def disturbance(runs: Sequence[Run], path: Path, title: str = "Disturbance estimate") -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    ax.plot(runs[0].t, runs[0].f_d, "k", lw=1.2, label="applied f_d")
    for r in runs:
        if r.f_hat is not None:
            ax.plot(r.t, r.f_hat, lw=0.8, label=f"{r.name} estimate")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("force [N]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def coil(runs: Sequence[Run], path: Path, u_max: float = 110.0, i_max: float = 50.0) -> Path:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for r in runs:
        a1.plot(r.t, r.current, lw=0.8, label=r.name)
        a2.plot(r.t, r.voltage, lw=0.6, label=r.name)
    for a, lim, unit in ((a1, i_max, "A"), (a2, u_max, "V")):
        a.axhline(lim, color="r", ls=":", lw=0.8)
        a.axhline(-lim, color="r", ls=":", lw=0.8)
        a.set_ylabel(f"{'current' if unit == 'A' else 'voltage'} [{unit}]")
    a1.set_title("Coil current and voltage (limits dotted)")
    a2.set_xlabel("time [s]")
    a1.legend(loc="upper right", fontsize=8)
    return _save(fig, path)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
