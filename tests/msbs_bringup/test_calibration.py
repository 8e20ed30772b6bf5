"""msbs calibrate: the fit recovers a changed force law; the file round-trips and is
refused, with the reason, when wrong; the estimator loads it."""

from __future__ import annotations

from pathlib import Path

import pytest

from msbs.loop.simulator import settings, simulate
from msbs.plant.calibration import CalibrationError, force_law, load, save
from msbs.plant.calibration import fit_points as fit
from msbs.plant.force import ForceLaw, PlantModel
from msbs_bringup.calibrate_cmd import simulated_points


def test_recovers_a_deliberately_changed_force_law(tmp_path: Path) -> None:
    model = settings("paper-sim", "none", "leso")
    plant = settings("paper-sim", "none", "leso", {"remanence": 0.66})  # g is 1.1x
    points = simulated_points(
        model, plant, [0.11, 0.12, 0.13], [0.5, -0.5, 1.5, -1.5], settle=1.0, average=0.3
    )
    cal = fit(points, model)
    assert cal.correction[0] == pytest.approx(1.1, abs=2e-4)
    assert abs(cal.current_quadratic) <= max(cal.current_quadratic_ci, 1e-7)
    path = save(cal, tmp_path / "cal.yaml")
    law = force_law(PlantModel.from_values(model), str(path))
    true = ForceLaw(PlantModel.from_values(plant))
    for x in (0.11, 0.12, 0.13):
        assert law.gain(x) == pytest.approx(true.gain(x), rel=5e-4)
    # The estimator with the calibration reads the static load right; without, 10 % off.
    errors = {}
    for cal_file in (str(path), ""):
        v = settings(
            "paper-sim",
            "step",
            "leso",
            {"calibration_file": cal_file, "disturbance_amplitude": 0.3},
        )
        res = simulate(
            v, 3.0, plant_values={**plant, "disturbance": "step", "disturbance_amplitude": 0.3}
        )
        errors[cal_file] = abs(sum(res.f_hat[-1000:]) / 1000 - 0.3)
    assert errors[str(path)] < 0.002  # measured 0.1 % of the load
    assert errors[""] == pytest.approx(0.3 * (1 - 1 / 1.1), rel=0.05)  # the model's 1/1.1


def test_wrong_or_missing_files_are_refused_by_name(tmp_path: Path) -> None:
    model = settings("paper-sim", "none", "leso")
    with pytest.raises(CalibrationError, match="no such file"):
        load(tmp_path / "nope.yaml", model)
    bad = tmp_path / "bad.yaml"
    bad.write_text("just: text\n")
    with pytest.raises(CalibrationError, match="not an msbs calibration"):
        load(bad, model)
    points = [(0.11, 10.0, -0.45), (0.12, 10.0, -0.453), (0.13, 10.0, -0.45), (0.12, 20.0, -0.906)]
    good = save(fit(points, model), tmp_path / "good.yaml")
    rig = settings("rig", "none", "leso")
    with pytest.raises(CalibrationError, match="made for another model: turns"):
        load(good, rig)
    text = good.read_text().replace("correction:\n- ", "correction:\n- .nan\n- ", 1)
    nan = tmp_path / "nan.yaml"
    nan.write_text(text)
    with pytest.raises(CalibrationError, match="correction"):
        load(nan, model)
    with pytest.raises(CalibrationError, match="no such file"):
        settings("paper-sim", "none", "leso", {"calibration_file": str(tmp_path / "x")})
        force_law(PlantModel.from_values(model), str(tmp_path / "x"))


def test_calibration_from_a_recorded_run_and_its_loads_yaml(tmp_path: Path) -> None:
    from simbag import write_sim_bag

    from msbs.params import ParamError
    from msbs_bringup.calibrate_cmd import bag_points

    over = {"disturbance_amplitude": 1.0}
    model = settings("paper-sim", "step", "leso", over)
    plant = settings("paper-sim", "step", "leso", {**over, "remanence": 0.66})
    res = simulate(model, 3.0, plant_values=plant)
    path = write_sim_bag(tmp_path / "cal-run", model, res)
    loads = tmp_path / "loads.yaml"
    loads.write_text(
        "loads:\n  - {start_s: 0.6, end_s: 0.95, force_N: 0.0}\n"
        "  - {start_s: 2.0, end_s: 2.5, force_N: 1.0}\n"
        "  - {start_s: 2.5, end_s: 3.0, force_N: 1.0}\n"
    )
    cal = fit(bag_points(str(path), str(loads)), model)
    assert cal.correction[0] == pytest.approx(1.1, abs=1e-3)
    loads.write_text("loads:\n  - {start_s: 2.0, end_s: 1.0, force_N: 1.0}\n")
    with pytest.raises(ParamError, match="load 0: need finite start_s < end_s"):
        bag_points(str(path), str(loads))
    loads.write_text("loads:\n  - {start_s: 20.0, end_s: 21.0, force_N: 1.0}\n")
    with pytest.raises(ParamError, match="holds no valid position sample"):
        bag_points(str(path), str(loads))
