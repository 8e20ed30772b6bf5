"""Figures a control engineer can read, drawn headless (Agg) from runs (report.Run).

One figure per case: the deviation x - r of every run (with a zoomed panel when the
runs' figures differ by more than ZOOM_RATIO), the applied disturbance with the estimates
of the runs that use one (a DISPLAY_S mean, thinned: the raw 2 kHz estimates hide the
truth), and the coil voltage (effort). Legends sit outside the axes and carry each run's
figure of merit (the swing, or the table's metric: `metric`) and voltage rms; the title
names the case. The sweep figure adds swing against voltage rms (the trade-off).

With `split` (the demo's figures) every estimate gets a panel of its own over the truth,
drawn on top of it (an estimate that tracks the load closely is otherwise hidden under
the truth line or under another run's estimate), and every run's voltage a panel of its
own with its own scale (the LESO's chatter at +-110 V otherwise covers the others' few
volts). Without it, one panel each, estimates above the truth, the largest voltage drawn
first so the smaller stay visible.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from msbs.analysis.metrics import SETTLE_S
from msbs_report.report import Run

ZOOM_RATIO = 5.0  # figures further apart than this get a zoomed panel of the small ones
DISPLAY_S = 0.005  # estimates are drawn as means over this window
# How a legend names each metric the table may give (msbs.analysis.metrics).
METRIC_TEXT = {"swing_mm": "swing", "max_dev_mm": "max deviation"}
# The line of the truth, under the estimates (Any: matplotlib types each keyword of plot
# apart, so a dict of mixed values needs it to be passed as **keywords).
TRUTH_STYLE: dict[str, Any] = {"color": "k", "lw": 1.0, "alpha": 0.45, "zorder": 2}
ESTIMATE_ZORDER = 3


def case(
    runs: Sequence[Run],
    path: Path,
    title: str,
    tradeoff: Sequence[tuple[str, float, float]] = (),
    *,
    metric: str = "swing_mm",
    labels: Mapping[str, str] | None = None,
    all_estimates: bool = False,
    split: bool = False,
    detail: tuple[float, float] | None = None,
) -> Path:
    """Deviation (+ zoom), disturbance and estimates, voltage; with `tradeoff` rows
    (label, voltage rms [V], swing [mm]) a fourth panel of swing against effort. The
    keyword options are `figure`'s."""
    fig, _ax = figure(
        runs,
        title,
        tradeoff,
        metric=metric,
        labels=labels,
        all_estimates=all_estimates,
        split=split,
        detail=detail,
    )
    return _save(fig, path)


def figure(
    runs: Sequence[Run],
    title: str,
    tradeoff: Sequence[tuple[str, float, float]] = (),
    *,
    metric: str = "swing_mm",
    labels: Mapping[str, str] | None = None,
    all_estimates: bool = False,
    split: bool = False,
    detail: tuple[float, float] | None = None,
) -> tuple[plt.Figure, dict[str, plt.Axes]]:
    """The figure of `case` and its panels by name: dev, zoom, dist, volt, trade; with
    `split`, dist:<run> per estimate and volt:<run> per run instead of dist and volt.

    metric: the figure of merit each legend gives (a key of METRIC_TEXT: the table's for
    these runs). labels: run name -> the name a legend gives it (default the run's).
    all_estimates: draw the estimate of a run that does not use it too (Fig. 8's k_m = 0).
    detail: (t0, t1) [s]: the estimate panels show that window only, every sample (a
    load held 5 ms is a solid band over 10 s), and say so.
    """
    if detail is not None and not detail[0] < detail[1]:
        raise ValueError(f"detail={detail!r}: a window (t0, t1) with t0 < t1 [s]")
    if metric not in METRIC_TEXT:
        raise ValueError(f"metric={metric!r}: a figure gives one of {', '.join(METRIC_TEXT)}")
    f = _Figure(list(runs), metric, labels or {}, all_estimates, split, detail, bool(tradeoff))
    f.deviation(title)
    f.disturbance()
    f.voltage()
    f.time_axes()
    if tradeoff:
        f.trade(tradeoff)
    f.legends()
    return f.fig, f.ax


class _Figure:
    """One figure of `figure` while it is drawn: the runs, their metrics, labels and
    colours, the panels chosen, and a method per panel (drawn in this order: deviation
    and zoom, disturbance and estimates, voltage, the shared time axes, trade-off)."""

    def __init__(
        self,
        runs: list[Run],
        metric: str,
        labels: Mapping[str, str],
        all_estimates: bool,
        split: bool,
        detail: tuple[float, float] | None,
        trade: bool,
    ) -> None:
        self.runs, self.detail = runs, detail
        self.names = {r.name: labels.get(r.name, r.name) for r in runs}
        self.stats = {r.name: r.metrics() for r in runs}
        self.merit = {n: _num(m[metric]) for n, m in self.stats.items()}
        self.small = min(self.merit.values()) if self.merit else 0.0
        self.zoomed = [r for r in runs if self.merit[r.name] <= 3.0 * max(self.small, 1e-9)]
        self.zoom = (
            len(runs) > 1 and self.small > 0 and max(self.merit.values()) > ZOOM_RATIO * self.small
        )
        self.estimated = [
            r for r in runs if (r.compensating or all_estimates) and r.f_hat is not None
        ]
        self.dists = (
            [f"dist:{r.name}" for r in self.estimated] if split and self.estimated else ["dist"]
        )
        self.volts = [f"volt:{r.name}" for r in runs] if split and len(runs) > 1 else ["volt"]
        self.panels = (
            ["dev"] + (["zoom"] if self.zoom else []) + self.dists + self.volts
            + (["trade"] if trade else [])
        )  # fmt: skip
        heights = {"dev": 3.0, "zoom": 2.2, "dist": 2.6, "volt": 2.6, "trade": 3.2}
        if split:
            heights.update({p: 1.9 for p in self.dists if p != "dist"})
            heights.update({p: 1.6 for p in self.volts if p != "volt"})
        self.fig, axes = plt.subplots(
            len(self.panels),
            1,
            figsize=(11, sum(heights[p] for p in self.panels)),
            gridspec_kw={"height_ratios": [heights[p] for p in self.panels]},
        )
        self.ax: dict[str, plt.Axes] = dict(zip(self.panels, np.atleast_1d(axes), strict=True))
        self.colors = {r.name: f"C{j}" for j, r in enumerate(runs)}
        self.what = METRIC_TEXT[metric]

    def _label(self, r: Run) -> str:
        m = self.stats[r.name]
        return (
            f"{self.names[r.name]}: {self.what} {self.merit[r.name]:.2f} mm, "
            f"{_num(m['voltage_rms_V']):.1f} V rms"
        )

    def deviation(self, title: str) -> None:
        """The deviation x - r of every run, and the zoom on the small ones."""
        ax, colors = self.ax, self.colors
        for r in self.runs:
            dev = (r.x - r.target) * 1e3
            ax["dev"].plot(r.t, dev, lw=0.9, color=colors[r.name], label=self._label(r))
        ax["dev"].set_ylabel("x - r [mm]")
        ax["dev"].set_title(
            "\n".join(textwrap.fill(t, 120) for t in title.splitlines()), fontsize=9
        )
        if not self.zoom:
            return
        for r in self.zoomed:
            ax["zoom"].plot(
                r.t, (r.x - r.target) * 1e3, lw=0.9, color=colors[r.name], label=self.names[r.name]
            )
        # Scaled to the measured window (the start-up transient would set the scale).
        d = np.concatenate([(r.x - r.target)[r.t >= SETTLE_S] * 1e3 for r in self.zoomed])
        if d.size and np.all(np.isfinite(d)):
            pad = 0.1 * max(float(np.ptp(d)), 1e-6)
            ax["zoom"].set_ylim(float(d.min()) - pad, float(d.max()) + pad)
        ax["zoom"].set_ylabel("x - r [mm]")
        ax["zoom"].set_title(
            f"zoom: the runs within 3x of the smallest {self.what} ({self.small:.2f} mm)",
            fontsize=9,
        )

    def _window(self, t: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.detail is None:
            return t, f
        sel = (t >= self.detail[0]) & (t <= self.detail[1])
        return t[sel], f[sel]

    def _estimate(self, a: plt.Axes, r: Run) -> None:
        assert r.f_hat is not None  # only the runs of `estimated` have an estimate
        detail = self.detail
        t, f = _display(r.t, r.f_hat) if detail is None else self._window(r.t, r.f_hat)
        err = self.stats[r.name].get("estimate_error_rms_N")
        a.plot(
            t,
            f,
            lw=0.9,
            color=self.colors[r.name],
            zorder=ESTIMATE_ZORDER,
            label=f"{self.names[r.name]} estimate "
            + (f"({DISPLAY_S * 1e3:g} ms mean)" if detail is None else "(every sample)")
            + ("" if err is None else f", error {_num(err):.3f} N rms"),
        )

    def disturbance(self) -> None:
        """The applied disturbance (the largest run's) under the estimates."""
        ax, estimated, detail = self.ax, self.estimated, self.detail
        truth = max(self.runs, key=lambda r: float(np.ptp(r.f_d)) if len(r.f_d) else 0.0)
        for p in self.dists:
            a = ax[p]
            a.plot(*self._window(truth.t, truth.f_d), label="applied f_d (truth)", **TRUTH_STYLE)
            for r in estimated if p == "dist" else [r for r in estimated if p == f"dist:{r.name}"]:
                self._estimate(a, r)
            a.set_ylabel("force [N]")
        if detail is not None:
            ax[self.dists[0]].set_title(
                f"estimate against the truth, {detail[0]:g}-{detail[1]:g} s only (every "
                "sample; over the whole run the load is a solid band)",
                fontsize=9,
            )
        if not estimated:
            ax["dist"].set_title("no run here uses a disturbance estimate", fontsize=9)

    def _voltage(self, a: plt.Axes, r: Run) -> None:
        m = self.stats[r.name]
        a.plot(
            r.t,
            r.voltage,
            lw=0.5,
            color=self.colors[r.name],
            label=f"{self.names[r.name]}: {_num(m['voltage_rms_V']):.1f} V rms, "
            f"{_num(m['voltage_rms_above_50Hz_V']):.1f} V above 50 Hz, "
            f"{100 * _num(m['saturated_fraction']):.1f} % saturated",
        )

    def voltage(self) -> None:
        """The coil voltage: the largest first on one panel, or a panel per run."""
        ax, stats = self.ax, self.stats
        if self.volts == ["volt"]:
            for r in sorted(self.runs, key=lambda r: -_num(stats[r.name]["voltage_rms_V"])):
                self._voltage(ax["volt"], r)
            ax["volt"].set_ylabel("coil voltage [V]")
            return
        for r in self.runs:
            self._voltage(ax[f"volt:{r.name}"], r)
            ax[f"volt:{r.name}"].set_ylabel("u [V]")
        ax[self.volts[0]].set_title(
            "coil voltage, a panel per run (each on its own scale)", fontsize=9
        )

    def time_axes(self) -> None:
        """One time axis for the time panels (the detail window its own), and the
        start-up shaded on the deviation."""
        ax, volts, dists, detail = self.ax, self.volts, self.dists, self.detail
        bottom = ax[volts[-1]]
        bottom.set_xlabel("time [s]")
        for p in self.panels:
            if p not in ("trade", volts[-1]) and not (detail is not None and p in dists):
                ax[p].sharex(bottom)
        if detail is not None:
            for p in dists:
                ax[p].set_xlim(*detail)
                ax[p].set_xlabel("time [s]", fontsize=8)
        t_end = max(float(r.t[-1]) for r in self.runs if len(r.t))
        if t_end > SETTLE_S:
            ax["dev"].axvspan(
                0.0,
                SETTLE_S,
                color="0.92",
                zorder=0,
                label=f"t < {SETTLE_S:g} s: start-up, not in the metrics",
            )

    def trade(self, tradeoff: Sequence[tuple[str, float, float]]) -> None:
        """Swing against voltage rms, a point per row (label, V rms, swing)."""
        a = self.ax["trade"]
        swept = {n.split("=", 1)[0] for n, _v, _s in tradeoff if "=" in n}
        for name, v_rms, swing in tradeoff:
            a.plot(v_rms, swing, "o", color=self.colors.get(name, "k"))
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

    def legends(self) -> None:
        """A grid on every panel, and its legend outside it."""
        for a in self.ax.values():
            a.grid(True, lw=0.3)
            if a.get_legend_handles_labels()[0]:
                a.legend(
                    loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7.5, borderaxespad=0.0
                )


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
