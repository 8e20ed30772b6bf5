"""The demo's 6-DOF table (issue 24, item 6; msbs_bringup.demo_dof6), on shortened cases:
each row's numbers are `msbs sim --dof 6`'s, the x-load rows' ratio is the 6-DOF x swing
over the one-axis `msbs sim` swing of the same scenario and controller, computed from the
two runs, and the verdict follows the ratio against the 10 % target."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from msbs_bringup import demo_dof6
from msbs_bringup.cli import main
from msbs_bringup.demo_dof6 import CASES_6DOF, TARGET, Outcome

SHORT_S = 4.0  # past the liftoff's 3 s x step; the issue's 10 s cases cost ~2 s each here
PICKED = ("6dof-square-dfcf", "6dof-random-pid", "6dof-y-step", "6dof-liftoff")


@pytest.fixture(scope="module")
def outcomes() -> list[Outcome]:
    by = {c.name: c for c in CASES_6DOF}
    cases = tuple(dataclasses.replace(by[n], duration=SHORT_S) for n in PICKED)
    return demo_dof6.run_cases(cases)


def _sim_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict[str, object]:
    assert main(["sim", *argv, "--duration", f"{SHORT_S:g}", "--json"]) == 0
    out: dict[str, object] = json.loads(capsys.readouterr().out)
    return out


def test_the_cases_are_the_issues() -> None:
    names = {c.name for c in CASES_6DOF}
    assert {"6dof-square-dfcf", "6dof-square-pid", "6dof-random-dfcf", "6dof-random-pid"} <= names
    assert {"6dof-y-step", "6dof-pitch-step", "6dof-aero", "6dof-liftoff"} <= names
    assert {c.duration for c in CASES_6DOF} == {10.0}  # the one-axis cases' length
    compared = {c.name: c.one_axis for c in CASES_6DOF if c.one_axis}
    assert sorted(compared.values()) == ["random", "random", "square", "square"]
    aero = next(c for c in CASES_6DOF if c.name == "6dof-aero")
    values = demo_dof6.values_of(aero)  # drag, side force, lift and a pitching moment
    assert values["disturbance"] == values["load_y"] == values["load_z"] == "aero"
    assert values["load_pitch"] == "step" and values["load_pitch_amplitude"] == 0.001


def test_the_ratio_is_computed_from_the_two_runs(
    outcomes: list[Outcome], capsys: pytest.CaptureFixture[str]
) -> None:
    rows = {str(r["case"]): r for r in demo_dof6.rows_6dof(outcomes)}
    for name, scenario, controller in (
        ("6dof-square-dfcf", "square", "dfcf"),
        ("6dof-random-pid", "random", "pid"),
    ):
        r = rows[name]
        one = _sim_json(capsys, "--scenario", scenario, "--controller", controller)
        assert r["one_axis_swing_mm"] == one["swing_mm"]
        ratio = float(r["x_mm"]) / float(one["swing_mm"])  # type: ignore[arg-type]
        assert r["ratio"] == pytest.approx(ratio, rel=1e-12)
        assert r["target_met"] is (abs(ratio - 1.0) <= TARGET) is True
        assert 0.9 < ratio < 1.1 and r["held"] is True
    # The 6-DOF square row is `msbs sim --dof 6`'s own numbers, axis by axis.
    six = _sim_json(capsys, "--dof", "6", "--scenario", "square", "--controller", "dfcf")
    axes = six["axes"]
    assert isinstance(axes, dict)
    r = rows["6dof-square-dfcf"]
    assert [r["x_mm"], r["y_mm"], r["z_mm"], r["pitch_mrad"], r["yaw_mrad"]] == [
        axes[a][f"swing_{'mm' if j < 3 else 'mrad'}"]
        for j, a in enumerate(("x", "y", "z", "pitch", "yaw"))
    ]
    assert r["condition_number_max"] == six["condition_number_max"]
    assert 0.0 < float(r["voltage_peak_V"]) < float(r["u_max_V"])  # type: ignore[arg-type]


def test_the_other_rows_and_the_verdict(outcomes: list[Outcome]) -> None:
    rows = {str(r["case"]): r for r in demo_dof6.rows_6dof(outcomes)}
    step = rows["6dof-y-step"]
    assert step["metric"] == "max_dev" and step["ratio"] is None and step["target_met"] is None
    assert float(step["y_mm"]) > 10 * float(step["z_mm"]) > 0.0  # type: ignore[arg-type]
    lift = rows["6dof-liftoff"]
    assert lift["held"] is True and "lift-off 0.452 s" in str(lift["note"])
    # A ratio outside the target says no: the verdict is the ratio's, not a label.
    x_mm = float(rows["6dof-square-dfcf"]["x_mm"])  # type: ignore[arg-type]
    far = dataclasses.replace(outcomes[0], one_axis_mm=x_mm * 1.2)
    (r,) = demo_dof6.rows_6dof([far])
    assert r["target_met"] is False and r["ratio"] == pytest.approx(1 / 1.2)
    text = demo_dof6.table_6dof(list(rows.values()), None)
    header = text.splitlines()[0]
    assert "6-DOF / one-axis" in header and "within 10 %" in header
    for line in text.splitlines()[2:]:
        assert line.count("|") == header.count("|"), line
    assert f"| {float(rows['6dof-square-dfcf']['ratio']):.3f} | yes |" in text  # type: ignore[arg-type]


def test_the_figures_and_files(outcomes: list[Outcome], tmp_path: Path) -> None:
    made = demo_dof6.figures_6dof(outcomes[:1], tmp_path)
    assert [p.name for p in made] == ["6dof-square-dfcf.png"] and made[0].stat().st_size > 1e4
    rows = demo_dof6.rows_6dof(outcomes)
    demo_dof6.write_6dof(tmp_path, demo_dof6.table_6dof(rows, None), rows, None)
    got = json.loads((tmp_path / "summary_6dof.json").read_text())
    assert [r["case"] for r in got["rows"]] == list(PICKED)
    assert "6dof-liftoff" in (tmp_path / "summary_6dof.md").read_text()
