"""The 6-DOF balance: the measured aerodynamic wrench on the rod from what a facility
measures, C1's pose and the ten coil currents (issue 24, item 4; docs/balance.md, "The
6-DOF balance"; docs/model-6dof.md, Sections 4, 5 and 11).

The rod obeys (docs/model-6dof.md Eqs. 14-15) m r'' = K_F I + F_aero + m g and, for the
axisymmetric rod with its angular momentum L = J_t w_perp + J_a s e (w_perp = e x e', s
the spin about the axis e), dL/dt = J_t e x e'' + J_a s' e + J_a s e' = K_tau I + tau_aero.
So the balance reads

    F_aero        = m r'' - K_F(pose) I - m g                                      (B1)
    tau_aero,perp = J_t e x e'' + J_a s e' - K_tau(pose) I                          (B2)

with K(pose) the wrench per ampere (msbs.sixdof.wrench, from the K table of
msbs.sixdof.table at the measured pose), m, J_t = J_yy and J_a = J_xx the rigid body's
(msbs.sixdof.rigid_body.inertia). As the one-axis balance (msbs.balance.model, Eq. 11 of
the paper) every term goes through one linear-phase FIR (the one-axis design: Kaiser,
flat to `bandwidth`, `stopband_db` down from half the output rate, decimated to
`output_rate`): K I and e through the FIR, r'' and e'' through its second difference, e'
through its central first difference; all share the delay (N + 1) / 2 samples, so each
reading is stamped with the instant it refers to and carries no lag.

**Roll.** The poles lie on the rod's axis, so K_tau I . e = 0 at every pose and current
(docs/model-6dof.md Section 4): the coils hold no roll, and C1 does not see roll (Section
10), so the spin s and its rate are not measured either. The roll torque tau_aero . e =
J_a s' + c_roll s is therefore **not measurable** by this balance (nor by any balance of
an axisymmetric rod that only sees the axis): the published torque is the component
perpendicular to the axis, with zero along e. In (B2) s is `assumed_roll_rate` (0 by
default: the simulated rod's roll rate stays near its start, 0; at 10 rad/s the term is
under 1 % of J_t e'' at the loop's bandwidth, docs Section 5).

The wrench is published as it acts on the rod, in the world frame of the coils (docs
Section 2: x from coil 0 towards coil 9, z up), the torque about the centre of mass; its
five named axes are the loads' (msbs.sixdof.loads): f_d = -F_x (the one-axis balance's
sign, positive towards coil 0), F_y, F_z, M_pitch = tau . p and M_yaw = tau . y' about
the rod's pitch and third axes at the measured attitude.

Lost samples and invalid ones (a C1 axis dropped, a current not valid, the rod's centre
out of the coil gap) are bridged by a straight line up to `max_bridge`; a longer gap
withholds every reading whose filter span holds it (counted, never published). Every
output instant after the first full span gives one reading, published or withheld. That
span, its sequencing, bridging and counts are the one-axis balance's (msbs.balance.span);
this module holds the columns and the reading (Eqs. B1-B2).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from msbs.balance.fir import design
from msbs.balance.model import AntiAlias, residual_noise
from msbs.balance.params import BALANCE_PARAMS
from msbs.balance.span import Span
from msbs.params import ParamError, ParamTable, Value, spec
from msbs.sixdof.coils import COILS, coil_set
from msbs.sixdof.params import SIXDOF_TABLE, SixDofSettings
from msbs.sixdof.rigid_body import inertia
from msbs.sixdof.table import WRENCH_TABLE_PARAMS, WrenchTable, WrenchTableSettings, hover_pose
from msbs.sixdof.wrench import WrenchModel

__all__ = [
    "NAMED_AXES",
    "SIXDOF_BALANCE_OWN",
    "SIXDOF_BALANCE_PARAMS",
    "SixDofBalance",
    "WrenchReading",
    "run",
]

FloatArray = NDArray[np.float64]

# The five measured axes, as msbs.sixdof.loads names the loads (f_d along -x).
NAMED_AXES: tuple[str, ...] = ("x", "y", "z", "pitch", "yaw")

# The balance's own parameters: the one-axis balance's filter and rate (the same specs,
# one definition), a full scale for the moments, and the roll rate the gyroscopic term
# of (B2) assumes.
SIXDOF_BALANCE_OWN = BALANCE_PARAMS.subset(
    ("output_rate", "bandwidth", "stopband_db", "full_scale", "max_bridge", "niceness")
) + ParamTable(
    (
        spec(
            "full_scale_moment",
            "N m",
            0.02,
            1e-6,
            10.0,
            "balance full scale of the pitching and yawing moments (the forces': "
            "full_scale): the quality figures are given as a fraction of it",
        ),
        spec(
            "assumed_roll_rate",
            "rad/s",
            0.0,
            -1000.0,
            1000.0,
            "the rod's spin in the gyroscopic term J_xx s e' of the measured moments: C1 "
            "does not see roll, so it is assumed (0: the rod does not spin)",
        ),
    )
)
# Everything the balance reads: its own, the rod and coils (the K model, mass, inertia,
# gravity, control period) and the K table's spacing.
SIXDOF_BALANCE_PARAMS = ParamTable.union(SIXDOF_BALANCE_OWN, SIXDOF_TABLE, WRENCH_TABLE_PARAMS)

# Columns of a sample in the span: K_F I (3), K_tau I (3), r (3), e (3).
_WIDTH = 12


@dataclass(slots=True)
class WrenchReading:
    """One 6-DOF balance reading: the newest `sample` of its filter span, the instant
    `t_ref` [s] it refers to (relative to sample 0), the wrench as it acts (world frame:
    `force` [N], `torque` [N m] about the centre of mass, perpendicular to the rod's axis),
    the five `named` axes (f_d = -F_x, F_y, F_z [N], M_pitch, M_yaw [N m]) and `valid`
    (no bad sample in the span: a withheld reading is not a measurement)."""

    sample: int
    t_ref: float
    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    named: tuple[float, float, float, float, float]
    valid: bool


def _checked(values: Mapping[str, object]) -> dict[str, Value]:
    """Every balance parameter of `values`, each checked against its spec (a missing one
    or one out of its range is refused by name)."""
    out: dict[str, Value] = {}
    for s in SIXDOF_BALANCE_PARAMS:
        if s.name not in values:
            raise ParamError(f"the 6-DOF balance needs {s.name!r}: missing from the values given")
        out[s.name] = s.check(values[s.name])
    return out


class SixDofBalance(Span[WrenchReading]):
    """Streaming 6-DOF balance (module docstring; no rclpy): ``push(k, pose, pose_valid,
    currents, currents_valid)`` takes sample k and returns the readings it completes; the
    span's sequencing, bridging and counts are msbs.balance.span's."""

    def __init__(self, values: Mapping[str, object]) -> None:
        p = _checked(values)
        model = SixDofSettings.from_values(p)
        self.dt = dt = model.control_period
        # The one-axis design's taps, bit for bit, without importing scipy.signal (1.4 s of
        # CPU, more than the loop's 10 s run: msbs.balance.fir).
        self.filter: AntiAlias = design(
            dt, float(p["output_rate"]), float(p["bandwidth"]), float(p["stopband_db"])
        )
        self.mass = model.model.mass
        j = inertia(model.model)
        self.j_axial, self.j_transverse = float(j[0]), float(j[1])
        self.weight = self.mass * model.gravity  # -m g along z
        self.spin = float(p["assumed_roll_rate"])
        self.full_scale = (float(p["full_scale"]),) * 3 + (float(p["full_scale_moment"]),) * 2
        self.x_hi = model.model.coil_distance
        self.table = WrenchTable(
            WrenchModel(coil_set(model), model.model),
            hover_pose(model),
            WrenchTableSettings.from_values(p),
        )
        h = self.filter.taps
        self.delay_samples = (len(h) + 1) / 2.0
        # One (3, n) product per reading: the FIR padded by a zero each side, its central
        # first difference and its second difference, all delayed (N + 1) / 2; oldest first.
        self._taps = np.vstack(
            (
                np.concatenate(([0.0], h, [0.0])),
                np.convolve(h, [0.5, 0.0, -0.5]) / dt,
                np.convolve(h, [1.0, -2.0, 1.0]) / (dt * dt),
            )
        )[:, ::-1].copy()
        # The columns of a span are one (n, 12) block, the product's right-hand side ("C").
        max_bridge = round(float(p["max_bridge"]) / dt)
        super().__init__(self._taps.shape[1], self.filter.factor, max_bridge, _WIDTH)
        self.in_gap = self.valid = False
        self.recent: deque[tuple[float, ...]] = deque(maxlen=max(round(float(p["output_rate"])), 2))

    @property
    def delay_s(self) -> float:
        """Age of the instant a reading refers to when it is computed [s]."""
        return self.delay_samples * self.dt

    def sample_vector(self, pose: Sequence[float], currents: Sequence[float]) -> list[float]:
        """One sample's columns: K_F I, K_tau I (world frame), r and e of the measured pose."""
        node, d = self.table.locate(pose)
        # K(p) I = (1, p - g) [K(g); dK/dp] I (docs Eq. 21), the currents applied first.
        w = np.array((1.0, *d)).dot(node.kst.reshape(6, 6, -1).dot(currents)).tolist()
        cp = math.cos(pose[3])
        e = [math.cos(pose[4]) * cp, math.sin(pose[4]) * cp, -math.sin(pose[3])]
        return [*w, pose[0], pose[1], pose[2], *e]

    def _reading(self, k: int, s: slice, ok: bool) -> WrenchReading:
        """The reading at output instant k of the span `s` (module docstring, Eqs. B1-B2)."""
        f, d1, d2 = self._taps.dot(self._values[s]).tolist()  # each 12: filtered, e', r'' and e''
        m = self.mass
        fx, fy, fz = m * d2[6] - f[0], m * d2[7] - f[1], m * d2[8] - f[2] + self.weight
        norm = math.sqrt(f[9] * f[9] + f[10] * f[10] + f[11] * f[11])
        ex, ey, ez = f[9] / norm, f[10] / norm, f[11] / norm
        jt, js = self.j_transverse, self.j_axial * self.spin
        ax, ay, az = d2[9], d2[10], d2[11]
        # J_t e x e'' + J_a s e' - K_tau I (Eq. B2)
        tx = jt * (ey * az - ez * ay) + js * d1[9] - f[3]
        ty = jt * (ez * ax - ex * az) + js * d1[10] - f[4]
        tz = jt * (ex * ay - ey * ax) + js * d1[11] - f[5]
        along = tx * ex + ty * ey + tz * ez  # the roll torque is not measured (docstring)
        tx, ty, tz = tx - along * ex, ty - along * ey, tz - along * ez
        # The rod frame (msbs.sixdof.pose.rod_frame): p = z x e / |.|, y' = e x p.
        h = math.hypot(ex, ey)
        px, py = -ey / h, ex / h
        yx, yy, yz = -ez * py, ez * px, ex * py - ey * px
        named = (-fx, fy, fz, tx * px + ty * py, tx * yx + ty * yy + tz * yz)
        if ok:
            self.recent.append(named)
        return WrenchReading(
            k, (k - self.delay_samples) * self.dt, (fx, fy, fz), (tx, ty, tz), named, ok
        )

    def push(
        self,
        k: int,
        pose: Sequence[float],
        pose_valid: Sequence[bool],
        currents: Sequence[float],
        currents_valid: bool,
    ) -> list[WrenchReading]:
        """Take sample k: C1's pose (x, y, z [m], pitch, yaw [rad]) with its per-axis flags
        and the ten coil currents [A] with theirs; returns the readings this sample
        completes, oldest first (none while an invalid run is held for bridging)."""
        if not self._sequenced(k):
            return []
        finite = math.isfinite(sum(pose)) and math.isfinite(sum(currents))
        self.in_gap = finite and 0.0 < pose[0] < self.x_hi
        self.valid = usable = bool(all(pose_valid) and currents_valid and finite and self.in_gap)
        if not usable:
            return [] if self._holds(k) else self._mark_bad(k)  # held: the next bridges it
        return self._measured(k, self.sample_vector(pose, currents))

    def noise_std(self) -> list[float]:
        """Per named axis, the noise of the last second of readings [N or N m] on the
        residual after the load (msbs.balance.model.residual_noise, the one-axis figure)."""
        r = np.array(self.recent, dtype=float).reshape(-1, 5)
        return [residual_noise(r[:, j]) for j in range(5)]


def run(
    values: Mapping[str, object],
    pose: FloatArray,
    currents: FloatArray,
    pose_valid: NDArray[np.bool_] | None = None,
    currents_valid: NDArray[np.bool_] | None = None,
) -> tuple[SixDofBalance, list[WrenchReading]]:
    """The balance over a whole recorded stream: `pose` (n, 5) as C1 measured it and
    `currents` (n, 10) as the current sensors did; validity from finiteness unless given."""
    bal = SixDofBalance(values)
    n = len(pose)
    if currents.shape != (n, COILS):
        raise ValueError(f"currents must be ({n}, {COILS}), got {currents.shape}")
    ok_p = np.isfinite(pose) if pose_valid is None else np.asarray(pose_valid, dtype=bool)
    ok_i = np.isfinite(currents).all(axis=1) if currents_valid is None else currents_valid
    outs: list[WrenchReading] = []
    poses, amps = pose.tolist(), currents.tolist()
    flags: list[list[bool]] = ok_p.reshape(n, 5).tolist()
    cflags: list[bool] = np.asarray(ok_i, dtype=bool).reshape(n).tolist()
    for k in range(n):
        outs += bal.push(k, poses[k], flags[k], amps[k], cflags[k])
    return bal, outs
