"""The oracle in the `msbs` CLI: `msbs sim --json` reports each controller's swing against
the oracle's (msbs/control/oracle.py, tested alone in tests/msbs/test_oracle.py), and
`msbs run` refuses the oracle (it needs the true disturbance, which no graph has)."""

import json

import pytest

from msbs_bringup.cli import main


def test_sim_json_reports_the_ratio_to_the_oracle(capsys: pytest.CaptureFixture) -> None:
    assert (
        main(["sim", "--scenario", "square", "--controller", "pid", "--duration", "2", "--json"])
        == 0
    )
    pid = json.loads(capsys.readouterr().out)
    assert (
        main(["sim", "--scenario", "square", "--controller", "oracle", "--duration", "2", "--json"])
        == 0
    )
    oracle = json.loads(capsys.readouterr().out)
    assert oracle["swing_vs_oracle"] == 1.0
    assert pid["oracle_swing_mm"] == oracle["swing_mm"]
    assert pid["swing_vs_oracle"] == pytest.approx(pid["swing_mm"] / oracle["swing_mm"])
    assert pid["swing_vs_oracle"] > 1.0


def test_the_graph_refuses_the_oracle(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "--controller", "oracle", "--dry-run"])
    assert exc.value.code == 2
    assert "oracle" in capsys.readouterr().err
