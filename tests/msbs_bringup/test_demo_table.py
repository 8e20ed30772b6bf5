"""The demo's comparison table: the oracle column against `msbs sim`'s ratio."""

import json

import numpy as np
import pytest

from msbs_bringup.cli import main
from msbs_bringup.demo_cmd import CASES, ORACLE_CAPTION, table
from msbs_bringup.report import Run
from msbs_bringup.simulator import settings, simulate


def _run(name: str) -> Run:
    """What load_run gives for the case's lockstep bag (lockstep equals the simulator)."""
    case = {c.name: c for c in CASES}[name]
    res = simulate(settings(case.preset, case.scenario, case.controller), case.duration)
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


def test_oracle_column_equals_msbs_sim_ratio(capsys: pytest.CaptureFixture) -> None:
    text, rows = table({n: _run(n) for n in ("square-pid", "square-leso")})
    assert "| vs oracle |" in text.splitlines()[0]
    by = {r["case"]: r for r in rows}
    assert (
        main(["sim", "--scenario", "square", "--controller", "leso", "--duration", "6", "--json"])
        == 0
    )
    sim = json.loads(capsys.readouterr().out)
    assert by["square-leso"]["ours_vs_oracle"] == pytest.approx(sim["swing_vs_oracle"], rel=1e-12)
    assert by["square-pid"]["ours_vs_oracle"] > by["square-leso"]["ours_vs_oracle"] > 1.0
    assert f"{sim['swing_vs_oracle']:.2f}x" in text
    assert "offline" in ORACLE_CAPTION
