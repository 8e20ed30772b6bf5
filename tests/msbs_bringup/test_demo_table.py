"""The demo's comparison table and figures (issue 25, item 6): the oracle column against
`msbs sim`'s ratio, the "vs paper" verdict computed from the numbers, and figures whose
legends give the table's own numbers (checked on the data given to the plot)."""

from __future__ import annotations

import json

import matplotlib.pyplot as plt
import numpy as np
import pytest

from msbs.loop.simulator import settings, simulate
from msbs_bringup import demo_cmd
from msbs_bringup.cli import main
from msbs_bringup.demo_cmd import (
    CASES,
    FIGURES,
    LAYOUT_TEXT,
    ORACLE_CAPTION,
    PAPER_FIGURE_S,
    REASONS,
    figure_args,
    paper_verdict,
    table,
)
from msbs_bringup.node_registry import LAYOUTS
from msbs_report import plots
from msbs_report.report import Run


def _run(name: str) -> Run:
    """What load_run gives for the case's lockstep bag (lockstep equals the simulator)."""
    case = {c.name: c for c in CASES}[name]
    res = simulate(
        settings(case.preset, case.scenario, case.controller, demo_cmd.model_overrides(case)),
        case.duration,
    )
    return Run(
        name,
        np.asarray(res.t),
        np.asarray(res.x),
        np.full(len(res.t), float(res.settings["target"])),
        np.asarray(res.f_d),
        np.asarray(res.f_hat),
        np.asarray(res.current),
        np.asarray(res.voltage),
        np.ones(len(res.t), dtype=bool),
        case.controller != "pid",
    )


@pytest.fixture(scope="module")
def runs() -> dict[str, Run]:
    return {c.name: _run(c.name) for c in CASES}


@pytest.fixture(scope="module")
def rows(runs: dict[str, Run]) -> dict[str, dict[str, object]]:
    return {str(r["case"]): r for r in table(runs)[1]}


def test_every_case_is_as_long_as_the_papers_figures() -> None:
    assert PAPER_FIGURE_S == 10.0
    assert {c.duration for c in CASES} == {PAPER_FIGURE_S}
    assert set(LAYOUT_TEXT) == set(LAYOUTS)  # every --compose layout is named


def test_oracle_column_equals_msbs_sim_ratio(
    runs: dict[str, Run], capsys: pytest.CaptureFixture
) -> None:
    text, rows = table({n: runs[n] for n in ("square-pid", "square-leso")})
    assert "| vs oracle |" in text.splitlines()[0]
    by = {r["case"]: r for r in rows}
    assert main(["sim", "--scenario", "square", "--controller", "leso", "--json"]) == 0  # 10 s
    sim = json.loads(capsys.readouterr().out)
    assert by["square-leso"]["ours_vs_oracle"] == pytest.approx(sim["swing_vs_oracle"], rel=1e-12)
    assert by["square-pid"]["ours_vs_oracle"] > by["square-leso"]["ours_vs_oracle"] > 1.0
    assert f"{sim['swing_vs_oracle']:.2f}x" in text
    assert "offline" in ORACLE_CAPTION


def test_each_row_says_how_it_compares_with_the_paper(
    runs: dict[str, Run], rows: dict[str, dict[str, object]]
) -> None:
    """10 s: the DFCF's 82 % on the square against the paper's 55 % and 84 % on the rig
    against 16.5 % are "better", with the reason the sweep found; the PIDs within 15 %
    of the paper's match; Fig. 8's verdicts match the paper's; the LESO has no figure."""
    got = {n: r["vs_paper"] for n, r in rows.items()}
    assert got == {
        "square-pid": "matches",  # 19.48 against 22 mm
        "square-dfcf": "better",  # 82 % against 55 %
        "square-leso": "",
        "random-pid": "worse",  # 9.25 against 7 mm
        "random-dfcf": "better",  # 49 % against 43 %
        "random-leso": "",
        "rig-step-pid": "matches",  # 5.84 against 5.63 mm
        "rig-step-dfcf": "better",  # 84 % against 16.5 %
        "rig-step-leso": "",
        "fig8-km100": "matches",  # converges, as the paper's
        "fig8-km105": "matches",  # diverges (small-signal unstable), as the paper's
    }
    for name, r in rows.items():
        if r["vs_paper"] in ("better", "worse"):
            assert r["why"] == REASONS[name] and r["why"]
        else:
            assert r["why"] == ""
    text = table(runs)[0]
    header = [h.strip() for h in text.splitlines()[0].strip("|").split("|")]
    assert "vs paper" in header and "why it differs" in header
    for line in text.splitlines()[2:]:  # no reason breaks the table's columns
        assert len(line.strip("|").split("|")) == len(header), line
    assert "0.13 H" in str(rows["square-dfcf"]["why"])
    assert "3.5 V/N" in str(rows["rig-step-dfcf"]["why"])


def test_the_verdict_is_computed_from_the_numbers(
    runs: dict[str, Run], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The same runs against other paper figures give other verdicts: nothing is a
    label fixed per case."""
    ours = {n: runs[n].metrics() for n in ("square-pid", "square-dfcf")}
    red = 1.0 - float(ours["square-dfcf"]["swing_mm"]) / float(ours["square-pid"]["swing_mm"])
    for paper_dfcf, want in (
        (22.0 * (1.0 - red), "matches"),  # the paper's reduction = ours (82 %)
        (22.0 * (1.0 - red + 0.04), "matches"),  # 4 points: within MATCH_POINTS
        (22.0 * (1.0 - red + 0.08), "better"),  # 8 points less reduction in the paper
        (1.0, "worse"),  # the paper's 95 %
    ):
        monkeypatch.setitem(demo_cmd.PAPER, "square", {"pid": 22.0, "dfcf": paper_dfcf})
        rows = {r["case"]: r for r in table({n: runs[n] for n in ours})[1]}
        assert rows["square-dfcf"]["vs_paper"] == want, paper_dfcf
        assert (rows["square-dfcf"]["why"] != "") == (want != "matches")
    pid = float(ours["square-pid"]["swing_mm"])
    for paper_pid, want in ((pid, "matches"), (pid * 1.3, "better"), (pid / 1.3, "worse")):
        assert paper_verdict({"ours_mm": pid, "paper_mm": paper_pid}) == want
    stable = {"small_signal_stable": True}
    assert paper_verdict({**stable, "paper_stable": True}) == "matches"
    assert paper_verdict({**stable, "paper_stable": False}) == "better"
    assert paper_verdict({"small_signal_stable": False, "paper_stable": True}) == "worse"
    assert paper_verdict({"ours_mm": 1.0, "paper_mm": None}) == ""


def _figure(
    spec_file: str, runs: dict[str, Run]
) -> tuple[demo_cmd.FigureArgs, plt.Figure, dict[str, plt.Axes]]:
    spec = next(s for s in FIGURES if s.file == spec_file)
    a = figure_args(spec, runs)
    assert a is not None
    fig, ax = plots.figure(
        a.runs,
        a.title,
        metric=a.metric,
        labels=a.labels,
        all_estimates=a.all_estimates,
        split=True,
        detail=a.detail,
    )
    return a, fig, ax


def _legend(ax: plt.Axes) -> list[str]:
    return [ln.get_label() for ln in ax.get_lines()]


def test_the_legends_give_the_tables_numbers(
    runs: dict[str, Run], rows: dict[str, dict[str, object]]
) -> None:
    """Fig. 11's legend gives the maximum deviation as the table does (the LESO's 0.38
    mm, not its 0.44 mm swing), and every figure's the table's metric for its cases."""
    for spec in FIGURES:
        a, fig, ax = _figure(spec.file, runs)
        try:
            dev = _legend(ax["dev"])
            for r in a.runs:
                row = rows.get(r.name)
                if row is None:  # fig4-pid-calm has no row
                    continue
                assert row["metric"] == spec.metric, (spec.file, r.name)
                want = f"{plots.METRIC_TEXT[spec.metric]} {float(row['ours_mm']):.2f} mm"  # type: ignore[arg-type]
                assert any(want in lb for lb in dev), (spec.file, want, dev)
                assert any(f"{float(row['voltage_rms_V']):.1f} V rms" in lb for lb in dev)  # type: ignore[arg-type]
        finally:
            plt.close(fig)
    _a, fig, ax = _figure("fig11_rig_step_position.png", runs)
    try:
        leso = next(lb for lb in _legend(ax["dev"]) if lb.startswith("rig-step-leso"))
        assert "max deviation 0.38 mm" in leso and "swing" not in leso
    finally:
        plt.close(fig)


def test_fig8_is_labelled_by_km_and_its_runs_are_one_length(runs: dict[str, Run]) -> None:
    a, fig, ax = _figure("fig8_km_estimates.png", runs)
    try:
        assert "every run 10 s" in a.title
        assert {len(r.t) for r in a.runs} == {round(PAPER_FIGURE_S / 0.0005)}
        dev = _legend(ax["dev"])
        for km in (0, 90, 100, 105):
            assert any(lb.startswith(f"k_m = {km} V/N: swing") for lb in dev), (km, dev)
        assert not any(lb.startswith(("square-", "fig8-")) for lb in dev)
        # k_m = 0 (the PID): its TD estimate is drawn too, as in the paper's Fig. 8.
        assert any("k_m = 0 V/N estimate" in lb for p, a_ in ax.items() for lb in _legend(a_))
    finally:
        plt.close(fig)


def test_fig9_hides_neither_an_estimate_nor_a_voltage(runs: dict[str, Run]) -> None:
    """Each estimate has a panel of its own, drawn above the truth, over a window where
    the 5 ms load can be read; each run's voltage has a panel and a scale of its own (the
    LESO's +-110 V no longer covers the others' few volts)."""
    a, fig, ax = _figure("fig9_random_position.png", runs)
    try:
        for name in ("random-dfcf", "random-leso"):
            lines = ax[f"dist:{name}"].get_lines()
            truth = next(ln for ln in lines if "truth" in ln.get_label())
            est = next(ln for ln in lines if ln.get_label().startswith(f"{name} estimate"))
            assert len(lines) == 2  # no other run's estimate on it
            assert est.get_zorder() > truth.get_zorder()
            assert (truth.get_alpha() or 1.0) < 1.0
            assert ax[f"dist:{name}"].get_xlim() == a.detail
            assert len(est.get_xdata()) == pytest.approx(0.25 / 0.0005, abs=2)  # every sample
        assert "dist:random-pid" not in ax  # the PID uses no estimate
        peaks = {}
        for r in a.runs:
            lines = ax[f"volt:{r.name}"].get_lines()
            assert [ln.get_label().split(":")[0] for ln in lines] == [r.name]
            lo, hi = ax[f"volt:{r.name}"].get_ylim()
            peaks[r.name] = hi - lo
        # The PID's panel is scaled to its own volts, not to the LESO's 220 V span.
        assert peaks["random-pid"] < 0.25 * peaks["random-leso"]
    finally:
        plt.close(fig)
