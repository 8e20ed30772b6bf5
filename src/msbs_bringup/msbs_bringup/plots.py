"""Figures a control engineer can read, drawn headless (Agg) from runs (report.Run).

One figure per case: the deviation x - r of every run (with a zoomed panel when the
swings differ by more than ZOOM_RATIO), the applied disturbance on top of the estimates
of the runs that use one (a DISPLAY_S mean, thinned: the raw 2 kHz estimates hide the
truth), and the coil voltage (effort; the largest drawn first so the smaller stay
visible). Legends sit outside the axes and carry each run's swing and voltage rms; the
title names the case. The sweep figure adds swing against voltage rms (the trade-off).
"""

from __future__ import annotations

import textwrap
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from msbs_bringup.metrics import SETTLE_S
from msbs_bringup.report import Run

ZOOM_RATIO = 5.0  # swings further apart than this get a zoomed panel of the small ones
DISPLAY_S = 0.005  # estimates are drawn as means over this window


def case(
    runs: Sequence[Run], path: Path, title: str, tradeoff: Sequence[tuple[str, float, float]] = ()
) -> Path:
    """Deviation (+ zoom), disturbance and estimates, voltage; with `tradeoff` rows
    (label, voltage rms [V], swing [mm]) a fourth panel of swing against effort."""
    fig, _ax = figure(runs, title, tradeoff)
    return _save(fig, path)


def figure(
    runs: Sequence[Run], title: str, tradeoff: Sequence[tuple[str, float, float]] = ()
) -> tuple[plt.Figure, dict[str, plt.Axes]]:
    """The figure of `case` and its panels by name (dev, zoom, dist, volt, trade)."""
    runs = list(runs)
    stats = {r.name: r.metrics() for r in runs}
    swings = {n: _num(m["swing_mm"]) for n, m in stats.items()}
    small = min(swings.values()) if swings else 0.0
    zoomed = [r for r in runs if swings[r.name] <= 3.0 * max(small, 1e-9)]
    zoom = len(runs) > 1 and small > 0 and max(swings.values()) > ZOOM_RATIO * small
    estimated = [r for r in runs if r.compensating and r.f_hat is not None]
    panels = (
        ["dev"] + (["zoom"] if zoom else []) + ["dist", "volt"] + (["trade"] if tradeoff else [])
    )
    heights = {"dev": 3.0, "zoom": 2.2, "dist": 2.6, "volt": 2.6, "trade": 3.2}
    fig, axes = plt.subplots(
        len(panels),
        1,
        figsize=(11, sum(heights[p] for p in panels)),
        gridspec_kw={"height_ratios": [heights[p] for p in panels]},
    )
    ax = dict(zip(panels, np.atleast_1d(axes), strict=True))
    colors = {r.name: f"C{j}" for j, r in enumerate(runs)}

    def label(r: Run) -> str:
        m = stats[r.name]
        return f"{r.name}: swing {swings[r.name]:.2f} mm, {_num(m['voltage_rms_V']):.1f} V rms"

    for r in runs:
        ax["dev"].plot(r.t, (r.x - r.target) * 1e3, lw=0.9, color=colors[r.name], label=label(r))
    ax["dev"].set_ylabel("x - r [mm]")
    ax["dev"].set_title("\n".join(textwrap.fill(t, 120) for t in title.splitlines()), fontsize=9)
    if zoom:
        for r in zoomed:
            ax["zoom"].plot(r.t, (r.x - r.target) * 1e3, lw=0.9, color=colors[r.name], label=r.name)
        # Scaled to the measured window (the start-up transient would set the scale).
        d = np.concatenate([(r.x - r.target)[r.t >= SETTLE_S] * 1e3 for r in zoomed])
        if d.size and np.all(np.isfinite(d)):
            pad = 0.1 * max(float(np.ptp(d)), 1e-6)
            ax["zoom"].set_ylim(float(d.min()) - pad, float(d.max()) + pad)
        ax["zoom"].set_ylabel("x - r [mm]")
        ax["zoom"].set_title(
            f"zoom: the runs within 3x of the smallest swing ({small:.2f} mm)", fontsize=9
        )
    a = ax["dist"]
    for r in estimated:
        t, f = _display(r.t, r.f_hat)  # type: ignore[arg-type]
        a.plot(
            t,
            f,
            lw=0.9,
            color=colors[r.name],
            alpha=0.8,
            label=f"{r.name} estimate ({DISPLAY_S * 1e3:g} ms mean)",
        )
    truth = max(runs, key=lambda r: float(np.ptp(r.f_d)) if len(r.f_d) else 0.0)
    a.plot(truth.t, truth.f_d, color="k", lw=1.4, zorder=5, label="applied f_d (truth)")
    a.set_ylabel("force [N]")
    if not estimated:
        a.set_title("no run here uses a disturbance estimate", fontsize=9)
    a = ax["volt"]
    for r in sorted(runs, key=lambda r: -_num(stats[r.name]["voltage_rms_V"])):
        m = stats[r.name]
        a.plot(
            r.t,
            r.voltage,
            lw=0.5,
            color=colors[r.name],
            label=f"{r.name}: {_num(m['voltage_rms_V']):.1f} V rms, "
            f"{_num(m['voltage_rms_above_50Hz_V']):.1f} V above 50 Hz, "
            f"{100 * _num(m['saturated_fraction']):.1f} % saturated",
        )
    a.set_ylabel("coil voltage [V]")
    a.set_xlabel("time [s]")
    for p in ("dev", "zoom", "dist"):
        if p in ax:
            ax[p].sharex(ax["volt"])
    t_end = max(float(r.t[-1]) for r in runs if len(r.t))
    if t_end > SETTLE_S:
        ax["dev"].axvspan(
            0.0,
            SETTLE_S,
            color="0.92",
            zorder=0,
            label=f"t < {SETTLE_S:g} s: start-up, not in the metrics",
        )
    if tradeoff:
        a = ax["trade"]
        swept = {n.split("=", 1)[0] for n, _v, _s in tradeoff if "=" in n}
        for name, v_rms, swing in tradeoff:
            a.plot(v_rms, swing, "o", color=colors.get(name, "k"))
            a.annotate(
                name.split("=", 1)[-1],
                (v_rms, swing),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=8,
            )
        a.set_xlabel("coil voltage rms [V] (t >= 1 s)")
        a.set_ylabel("swing [mm] (log)")
        a.set_yscale("log")
        a.set_title(
            "rejection against effort, lower left is better"
            + (f" (points: {', '.join(sorted(swept))})" if swept else ""),
            fontsize=9,
        )
    for a in ax.values():
        a.grid(True, lw=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, borderaxespad=0.0)
    return fig, ax


def _num(v: object) -> float:
    """A metric as a float for a label or a sort key: 0.0 where it has no value (None)."""
    return float(v) if isinstance(v, int | float) else 0.0


def _display(t: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Means over DISPLAY_S windows, one point per window."""
    if len(t) < 2:
        return t, f
    n = max(1, round(DISPLAY_S / float(t[1] - t[0])))
    m = len(t) // n * n
    return t[:m].reshape(-1, n).mean(axis=1), f[:m].reshape(-1, n).mean(axis=1)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
