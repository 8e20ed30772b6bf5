"""msbs identify: L, R, g and m within 2 % from 10 s of simulated data with noise on."""

from __future__ import annotations

import pytest

from msbs.analysis.identify import fit_rod, propose_gains
from msbs.loop.simulator import settings
from msbs.params import ParamError
from msbs.plant.force import ForceLaw, PlantModel
from msbs_bringup.identify_cmd import identify, sim_data


@pytest.mark.parametrize("preset", ["paper-sim", "rig"])
def test_identified_within_2_percent_and_gains_by_the_rules(preset: str) -> None:
    values = settings(preset, "square", "pid", {"excitation": "prbs"})
    assert values["ccd_noise"] > 0 and values["current_noise"] > 0
    ident = identify(sim_data(values, 10.0), values)
    x = ident["x_mean"].value
    truth = {
        "R": values["resistance"],
        "L": values["inductance"],
        "mass": values["mass"],
        "g": ForceLaw(PlantModel.from_values(values)).gain(x),
    }
    for k, v in truth.items():
        assert ident[k].value == pytest.approx(v, rel=0.02), k
        assert ident[k].ci95 > 0.0
    gains = propose_gains(values, ident, values)
    for k in ("k_p", "k_i", "k_d", "k_c", "k_m"):
        assert gains[k] == pytest.approx(values[k], rel=0.03), k


def test_a_plant_heavier_than_the_model_is_seen() -> None:
    from msbs.loop.simulator import simulate

    model = settings("paper-sim", "square", "pid", {"excitation": "prbs"})
    plant = {**model, "mass": 0.08, "inductance": 0.055}
    res = simulate(model, 10.0, plant_values=plant)
    data = {"u": res.voltage, "i": res.current_measured, "y": res.y, "f": res.f_d}
    import numpy as np

    ident = identify({k: np.asarray(v) for k, v in data.items()}, model)
    assert ident["mass"].value == pytest.approx(0.08, rel=0.02)
    assert ident["L"].value == pytest.approx(0.055, rel=0.02)


def test_no_known_load_variation_is_refused() -> None:
    import numpy as np

    values = settings("paper-sim", "none", "pid")
    n = 4000
    with pytest.raises(ParamError, match="only g/m is identifiable"):
        fit_rod(np.full(n, 0.12), np.zeros(n), np.zeros(n), 5e-4, values)


def test_identify_reads_a_recorded_run_on_the_rig_preset(tmp_path) -> None:
    from simbag import write_sim_bag

    from msbs.loop.simulator import simulate
    from msbs_bringup.identify_cmd import bag_data

    values = settings("rig", "square", "pid", {"excitation": "prbs"})
    res = simulate(values, 10.0)
    path = write_sim_bag(tmp_path / "ident", values, res)
    data = bag_data(str(path), float(values["u_max"]))
    assert len(data["u"]) == len(res.t)
    ident = identify(data, settings("rig", "none", "pid"))
    assert ident["R"].value == pytest.approx(0.5, rel=0.02)
    assert ident["L"].value == pytest.approx(0.010, rel=0.02)
    assert ident["mass"].value == pytest.approx(0.078, rel=0.02)
