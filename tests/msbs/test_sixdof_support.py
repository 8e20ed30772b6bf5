"""The support under the rod (msbs.sixdof.support, docs/model-6dof.md Section 18): it holds
the resting rod still (no drift, a bounded sag, it never pulls), a rod dropped onto it comes
to rest, the loop's plant is unchanged while the rod is out of its reach, and values the
inner step cannot resolve are refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.params import ParamError
from msbs.sixdof.loop_plant import LoopPlant
from msbs.sixdof.params import SixDofSettings
from msbs.sixdof.simulator import settings_6dof, simulate_6dof
from msbs.sixdof.support import Support, SupportSettings, min_jerk
from msbs.sixdof.table import hover_pose

PRESETS = ("paper-sim", "rig")


def _plant(preset: str, **over: object) -> tuple[LoopPlant, Support, SupportSettings]:
    s = SixDofSettings.from_table(preset)
    p = LoopPlant(s)
    ss = SupportSettings.from_table(preset, {"support": "edges", **over})
    m = s.model
    sup = Support(ss, m.rod_radius, m.rod_length, m.mass, float(p.J[1]), hover_pose(s)[0], p.dt)
    p.support = sup
    return p, sup, ss


def _rest(p: LoopPlant, sup: Support, steps: int) -> tuple[list[float], list[float]]:
    """Step `p` with no current; every step's lowest normal force and top penetration."""
    normals, pens = [], []
    for _ in range(steps):
        p.step([0.0] * 10)
        _, _, n = sup.wrench(p._r, p._v, p.axis, [0.0, 0.0, 0.0])
        normals.append(min(n))
        pens.append(max(sup.penetrations(p._r, p.axis)))
    return normals, pens


@pytest.mark.parametrize("preset", PRESETS)
def test_the_support_holds_the_resting_rod_still(preset: str) -> None:
    p, sup, ss = _plant(preset)
    x = float(hover_pose(p.settings)[0])
    p.reset(np.array([x, 0.0, ss.support_z]))
    normals, pens = _rest(p, sup, 2000)  # 1 s
    weight = p.m * p.settings.gravity
    each = weight / (4.0 * math.cos(ss.support_notch))  # four flanks, tilted by the notch
    sag = each / ss.support_stiffness
    # Settled on the static penetration (9.9-10.9 um per flank).
    assert max(pens[-200:]) == pytest.approx(sag, rel=1e-6)
    assert max(pens) < 2.0 * sag  # no penetration beyond twice the static one
    _, _, n = sup.wrench(p._r, p._v, p.axis, [0.0, 0.0, 0.0])
    assert n == pytest.approx((each,) * 4, rel=1e-9)
    assert min(normals) >= 0.0  # it pushes, never pulls
    # No drift along the support, no turn, and at rest.
    assert abs(p._r[0] - x) < 1e-12 and abs(p._r[1]) < 1e-12
    assert max(abs(a) for a in p.pose[3:]) < 1e-12
    assert max(abs(v) for v in p._v) < 1e-9
    assert p.in_gap


@pytest.mark.parametrize("preset", PRESETS)
def test_a_rod_dropped_onto_the_support_comes_to_rest(preset: str) -> None:
    p, sup, ss = _plant(preset)
    x = float(hover_pose(p.settings)[0])
    # 2 mm above it, a little tilted and drifting sideways.
    p.reset(np.array([x, 0.0, ss.support_z + 0.002]), v=np.array([0.0, 0.01, 0.0]))
    normals, pens = _rest(p, sup, 4000)  # 2 s
    assert min(normals) >= 0.0
    assert max(pens) < 0.2e-3  # the impact's deepest penetration
    sag = p.m * p.settings.gravity / (4.0 * math.cos(ss.support_notch) * ss.support_stiffness)
    assert max(pens[-200:]) == pytest.approx(sag, rel=1e-3)
    assert max(abs(v) for v in p._v) < 1e-6
    # The notches centred the sideways drift.
    assert abs(p._r[1]) < 1e-5 and p.in_gap


def test_friction_holds_below_mu_n_and_slides_above() -> None:
    p, sup, ss = _plant("paper-sim")
    x = float(hover_pose(p.settings)[0])
    p.reset(np.array([x, 0.0, ss.support_z]))
    _rest(p, sup, 400)
    limit = ss.support_friction * p.m * p.settings.gravity / math.cos(ss.support_notch)
    x0 = p._r[0]
    for _ in range(400):  # half the Coulomb limit along x: creep only (the viscous core)
        p.step([0.0] * 10, [0.5 * limit, 0.0, 0.0])
    creep = abs(p._r[0] - x0)
    x1 = p._r[0]
    for _ in range(400):  # twice the limit: it slides
        p.step([0.0] * 10, [2.0 * limit, 0.0, 0.0])
    assert abs(p._r[0] - x1) > 10.0 * creep


def test_out_of_reach_the_plant_is_unchanged() -> None:
    # The hover scenario with the support under it (5 mm below): bit for bit the same run.
    plain = simulate_6dof(settings_6dof("paper-sim", "hover"), 0.6, check=False)
    over = {"support": "edges"}
    with_sup = simulate_6dof(settings_6dof("paper-sim", "hover", "dfcf", over), 0.6, check=False)
    for name in ("pose", "currents", "voltages", "estimates"):
        assert np.array_equal(getattr(plain, name), getattr(with_sup, name)), name


def test_min_jerk_is_smooth_and_bounded() -> None:
    taus = np.linspace(-0.5, 1.5, 2001)
    s = np.array([min_jerk(t) for t in taus])
    assert s[0].tolist() == [0.0, 0.0, 0.0] and s[-1].tolist() == [1.0, 0.0, 0.0]
    assert np.all(np.diff(s[:, 0]) >= 0.0)
    assert s[:, 1].max() == pytest.approx(1.875, rel=1e-3)  # the peak rate 15/8
    assert abs(s[:, 2]).max() == pytest.approx(10.0 / math.sqrt(3.0), rel=1e-3)


@pytest.mark.parametrize(
    "over,name",
    [
        ({"support_stiffness": 1e7}, "support_stiffness"),
        ({"support_damping": 5000.0}, "support_damping"),
        ({"support_friction_damping": 5000.0}, "support_friction_damping"),
        ({"support_spacing": 0.2}, "support_spacing"),
        ({"support_friction": -0.1}, "support_friction"),
        ({"support": "cradle"}, "support"),
        ({"support_substeps": 0}, "support_substeps"),
    ],
)
def test_bad_parameters_are_refused_by_name(over: dict[str, object], name: str) -> None:
    with pytest.raises(ParamError, match=name):
        _plant("rig", **over)
