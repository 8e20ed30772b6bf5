"""`msbs analyze`: sine sweeps of the offline loop against the linearised loop."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from msbs.analysis.frequency import fit_sine, log_frequencies, measure
from msbs_bringup.cli import main


@pytest.mark.parametrize("controller", ["pid", "dfcf", "leso"])
def test_measured_and_predicted_gain_agree_where_linear(controller: str) -> None:
    pts = measure("paper-sim", controller, [0.5, 10.0, 100.0], 1e-3)
    for p in pts:
        assert abs(p.diff_db) < 0.1, (controller, p)  # the target is 1 dB
        assert abs(p.measured_phase_deg - p.predicted_phase_deg) < 1.0, (controller, p)
        assert p.saturated_fraction == 0.0
    # The loop rejects what it was built for: at 0.5 Hz each compensator beats the PID.
    if controller != "pid":
        pid = measure("paper-sim", "pid", [0.5], 1e-3)[0]
        assert pts[0].measured < 0.2 * pid.measured


def test_they_part_where_the_chopper_limits() -> None:
    # 1 N at 30 Hz asks the oracle for ~+-22 A at 30 Hz: L dI/dt ~ 200 V > u_max = 110 V.
    p = measure("paper-sim", "oracle", [30.0], 1.0)[0]
    assert p.saturated_fraction > 0.5
    assert abs(p.diff_db) > 1.0


def test_fit_recovers_a_known_sine() -> None:
    t = np.arange(4000) * 5e-4
    x = 0.3 * np.sin(2 * math.pi * 7 * t + 0.4) + 1e-3 + 2e-4 * t
    c = fit_sine(t, x, 7.0)
    assert abs(c) == pytest.approx(0.3, rel=1e-9)
    assert math.atan2(c.imag, c.real) == pytest.approx(0.4, abs=1e-9)
    assert log_frequencies(0.1, 100.0, 1) == pytest.approx([0.1, 1.0, 10.0, 100.0])


def test_cli_writes_json_and_png(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert (
        main(
            [
                "analyze",
                "--controllers",
                "pid",
                "oracle",
                "--freqs",
                "2",
                "40",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "worst |measured - predicted|" in out
    doc = json.loads((tmp_path / "frequency_response.json").read_text())
    assert set(doc["controllers"]) == {"pid", "oracle"}
    assert [p["freq_hz"] for p in doc["controllers"]["pid"]] == [2.0, 40.0]
    assert doc["worst_diff_db"] < 1.0
    png = (tmp_path / "frequency_response.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


@pytest.mark.parametrize(
    "args,words",
    [
        (["--freqs", "1500"], ["Nyquist"]),
        (["--freqs", "-1"], ["positive"]),
        (["--amplitude", "0"], ["amplitude"]),
        (["--set", "k_m=200"], ["unstable"]),
    ],
)
def test_bad_input_is_refused_naming_it(
    args: list, words: list, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    base = ["analyze", "--controllers", "dfcf", "--no-plot", "--out", str(tmp_path)]
    assert main(base + (["--freqs", "1"] if "--freqs" not in args else []) + args) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err
