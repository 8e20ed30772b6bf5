"""Attitude conventions (msbs.sixdof.pose, docs/model-6dof.md Eq. 13) and the 6-DOF
parameters (msbs.sixdof.params): the quaternion, the axis and the angles agree, and
the lateral circuits' defaults are the air-core estimate they say they are."""

from __future__ import annotations

import math

import numpy as np
import pytest

from msbs.params import PRESETS, ParamError
from msbs.sixdof.coils import (
    WINDING_RADIUS,
    air_core_inductance,
    coil_set,
    scaled_resistance,
)
from msbs.sixdof.params import SIXDOF_PARAMS, SixDofSettings
from msbs.sixdof.pose import (
    angles_from_axis,
    axis_from_angles,
    quat_from_angles,
    quat_multiply,
    rod_axis,
    rod_frame,
    rotation_matrix,
)


@pytest.mark.parametrize("pitch,yaw,roll", [(0.0, 0.0, 0.0), (0.1, -0.2, 0.3), (-0.4, 1.0, 2.0)])
def test_quaternion_axis_and_angles_agree(pitch: float, yaw: float, roll: float) -> None:
    q = quat_from_angles(pitch, yaw, roll)
    rot = rotation_matrix(q)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(rod_axis(q), rot[:, 0], atol=1e-15)
    np.testing.assert_allclose(rod_axis(q), axis_from_angles(pitch, yaw), atol=1e-15)
    assert angles_from_axis(rod_axis(q)) == pytest.approx((pitch, yaw), abs=1e-14)
    # Roll turns the body about e alone.
    np.testing.assert_allclose(rod_axis(quat_from_angles(pitch, yaw)), rod_axis(q), atol=1e-15)
    # The z-y-x order: yaw about z, then pitch, then roll.
    qz = np.array([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])
    qy = np.array([math.cos(pitch / 2), 0, math.sin(pitch / 2), 0])
    qx = np.array([math.cos(roll / 2), math.sin(roll / 2), 0, 0])
    np.testing.assert_allclose(quat_multiply(quat_multiply(qz, qy), qx), q, atol=1e-15)


def test_rod_frame_is_right_handed_and_its_p_axis_is_the_pitch_axis() -> None:
    pitch, yaw = 0.2, -0.5
    e = axis_from_angles(pitch, yaw)
    p, y = rod_frame(e)
    np.testing.assert_allclose(np.array([e, p, y]) @ np.array([e, p, y]).T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(np.cross(e, p), y, atol=1e-15)
    h = 1e-7  # turning about p changes the pitch alone
    de = (axis_from_angles(pitch + h, yaw) - axis_from_angles(pitch - h, yaw)) / (2 * h)
    np.testing.assert_allclose(de, np.cross(p, e), atol=1e-8)
    with pytest.raises(ValueError, match="vertical"):
        rod_frame(np.array([0.0, 0.0, 1.0]))


@pytest.mark.parametrize("preset", PRESETS)
def test_lateral_circuit_defaults_are_the_air_core_estimate(preset: str) -> None:
    s = SixDofSettings.from_table(preset)
    m = s.model
    # The winding radius reproduces the x coils' inductance the seed gives ...
    assert air_core_inductance(m.turns, m.coil_radius, WINDING_RADIUS) == pytest.approx(
        s.inductance, rel=0.01
    )
    # ... and gives the lateral coils', whose resistance scales with the wire length.
    lat = air_core_inductance(s.lateral_turns, s.lateral_radius, WINDING_RADIUS)
    assert s.lateral_inductance == pytest.approx(lat, rel=0.005)
    r = scaled_resistance(s.resistance, s.lateral_turns, s.lateral_radius, m.turns, m.coil_radius)
    assert s.lateral_resistance == pytest.approx(r, rel=0.005)
    with pytest.raises(ValueError, match="winding_radius"):
        air_core_inductance(100, 0.03, 0.05)


@pytest.mark.parametrize("preset", PRESETS)
def test_stations_sit_at_the_poles_of_the_rod_hovering_mid_gap(preset: str) -> None:
    s = SixDofSettings.from_table(preset)
    mid, half = s.model.coil_distance / 2, s.model.rod_length / 2
    assert s.head_coils_x == pytest.approx(mid + half)
    assert s.tail_coils_x == pytest.approx(mid - half)


def test_coil_set_follows_the_seeds_numbering() -> None:
    c = coil_set(SixDofSettings.from_table("paper-sim"))
    assert c.count == 10
    np.testing.assert_allclose(c.centres[0], 0.0)
    np.testing.assert_allclose(c.centres[9], [0.24, 0.0, 0.0])
    np.testing.assert_allclose(c.axes[[0, 9]], [[1, 0, 0], [-1, 0, 0]])
    z_coils, y_coils = [1, 3, 5, 7], [2, 4, 6, 8]
    assert np.all(c.axes[z_coils, 2] != 0) and not c.axes[z_coils, :2].any()
    assert np.all(c.axes[y_coils, 1] != 0) and not c.axes[y_coils][:, [0, 2]].any()
    np.testing.assert_allclose(c.centres[1:5, 0], 0.168)  # the head station
    np.testing.assert_allclose(c.centres[5:9, 0], 0.072)  # the tail station
    # Every lateral coil faces the x axis from lateral_offset away.
    lateral = c.centres[1:9, 1:]
    np.testing.assert_allclose(np.linalg.norm(lateral, axis=1), 0.06)
    np.testing.assert_allclose(c.axes[1:9, 1:], -lateral / 0.06)


def test_every_new_parameter_is_documented_and_checked() -> None:
    for p in SIXDOF_PARAMS:
        assert p.description and p.unit is not None
    with pytest.raises(ParamError, match="lateral_offset=0.001 is out of range"):
        SixDofSettings.from_table("paper-sim", {"lateral_offset": 0.001})
    with pytest.raises(ParamError, match="holds no parameter 'lateral_ofset'"):
        SixDofSettings.from_table("paper-sim", {"lateral_ofset": 0.07})
    s = SixDofSettings.from_table("rig", {"lateral_turns": 300})
    assert s.lateral_turns == 300 and s.model.turns == 252
