"""Coil allocation: the currents that give a demanded wrench at the measured pose, within
each coil's current limit and voltage headroom (docs/model-6dof.md, Section 12).

The demand w = (F_x, F_y, F_z, tau_p, tau_y') and K5(pose) (msbs.sixdof.wrench, the
5 x 10 wrench per ampere at the measured pose, recomputed every cycle) give five equations
in ten currents. Among their solutions the allocation takes the one of least weighted norm
sum_k c_k I_k^2 (c_k = 1 for the x coils, allocation_lateral_weight for coils 1-8):

    I* = C^-1 K5^T (K5 C^-1 K5^T)^-1 w                                                (23)

Each coil's reference must also lie in its box [lo_k, hi_k]: the current limit |I| <= i_max,
and the voltage headroom, the references its current loop u = k_c (I* - I) + r_hat I can
follow from the present current I without the chopper saturating:

    (-u_max - r_hat I) / k_c <= I* - I <= (u_max - r_hat I) / k_c                    (24)

Every cycle the fast path takes Eq. 23 from `AllocationTable`: its matrix
P = C^-1 K5^T (K5 C^-1 K5^T)^-1, tabulated on the K table's nodes as K5 is
(msbs.sixdof.table, docs Eq. 21), P(p) = P(g) + sum_j dP/dp_j (g) (p_j - g_j), with dP
the exact derivative of Eq. 23 along K5's own (dM = dK C K^T + K C dK^T,
dP = C dK^T M^-1 - P dM M^-1). Its error is second order: over the working volume the
wrench it allocates misses the demand by at most 4e-5 of it (as the table's K5 misses the
exact K), the currents differ from Eq. 23's by up to 5e-4 of the largest, along K5's null
space, which gives no wrench. One product of a 20 x 40 matrix with (w, (p_j - g_j) w, I)
gives the references and the current loops' voltages: a 5 x 5 solve and its checks cost
four times as much (the cost of a numpy call dominates arithmetic on these sizes).

When Eq. 23 leaves the box, the coils beyond it are fixed at their bound and the rest take
the remaining demand by Eq. 23 again, until no coil is beyond (the redistributed
pseudo-inverse of control allocation: Durham, Bordignon and Beck, *Aircraft Control
Allocation*, Wiley 2017, Section 5.4). If fewer than five coils stay free, or the free ones
cannot push some axis, the demand is met as closely as the box allows: the bounded least
squares min |S (K5 I - w)|^2 + eps |I|_C^2 over the box (`box_least_squares`, a primal
active-set method for the box-constrained quadratic; eps = 1e-12 of S K5's scale only makes
the answer unique among equally good ones), S dividing the torque rows by the pole lever
l1/2 as cond(K) does. The demand is then *unmet*: `Allocation.unmet` says so,
`residual` says by how much on each axis, and `Allocator.counts` counts it.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from numpy.typing import NDArray

from msbs.sixdof.table import Node, WrenchTable

__all__ = ["UNMET", "Allocation", "AllocationTable", "Allocator", "box_least_squares"]

FloatArray = NDArray[np.float64]

UNMET: Final = "unmet_demands"  # Allocator.counts: cycles whose demand the box could not meet
REDISTRIBUTED: Final = "redistributed"  # ... met with some coils fixed at a bound
_NO_MISS = np.zeros(5)
_NO_MISS.flags.writeable = False
# The fast path's z = (w, d_0 w, ..., d_4 w, I) as 40 native doubles (Allocator.fast),
# packed into the buffer of a view made once.
_Z40 = struct.Struct("=40d")
_pack40 = _Z40.pack_into
# Below this reciprocal condition number the free coils cannot push some axis: the
# redistribution stops and the bounded least squares decides.
_RCOND = 1e-10


@dataclass(slots=True)
class Allocation:
    """One cycle's allocation: the current references [A] (10), the wrench they give (5),
    the current loops' voltages [V] (10: u = k_c (I* - I) + r_hat I), the miss on each axis
    (achieved - demanded, force or torque units), whether the demand was unmet, and
    whether some coils sit at a bound (``limited``)."""

    currents: FloatArray
    achieved: FloatArray
    voltages: FloatArray
    residual: FloatArray = field(default_factory=lambda: _NO_MISS)
    unmet: bool = False
    limited: bool = False


class Allocator:
    """Eq. 23 within the box of Eq. 24 (module docstring).

    `weights` (10) are the c_k; `i_max`, `u_max`, `k_c`, `r_hat` (10 each) the coils' limits
    and current loops; `lever` the pole lever l1/2 [m] that scales the torque rows;
    `tolerance` [N] the miss (scaled) beyond which a demand counts as unmet."""

    __slots__ = (
        "_open",
        "_out",
        "_z",
        "_z_buf",
        "counts",
        "i_lim",
        "i_max",
        "im_list",
        "inv_imax",
        "inv_kc",
        "inv_umax",
        "inv_w",
        "k_c",
        "kc_list",
        "lever_scale",
        "lim_min",
        "r_hat",
        "r_k",
        "rk_list",
        "tol",
        "u_lim",
        "u_max",
        "um_list",
        "uniform",
    )

    def __init__(
        self,
        weights: FloatArray,
        i_max: FloatArray,
        u_max: FloatArray,
        k_c: FloatArray,
        r_hat: FloatArray,
        lever: float,
        tolerance: float,
    ) -> None:
        if not np.all(np.asarray(weights) > 0.0):
            raise ValueError(f"allocation weights must be positive, got {weights!r}")
        self.inv_w = 1.0 / np.asarray(weights, dtype=np.float64)
        self.i_max = np.asarray(i_max, dtype=np.float64)
        self.u_max = np.asarray(u_max, dtype=np.float64)
        self.k_c = np.asarray(k_c, dtype=np.float64)
        self.r_hat = np.asarray(r_hat, dtype=np.float64)
        self.r_k = self.r_hat - self.k_c
        self.kc_list = self.k_c.tolist()
        self.rk_list = self.r_k.tolist()
        self.um_list = self.u_max.tolist()
        self.im_list = self.i_max.tolist()
        self.uniform = bool(
            np.all(self.u_max == self.u_max[0]) and np.all(self.i_max == self.i_max[0])
        )
        self.u_lim = float(self.u_max[0])
        self.i_lim = float(self.i_max[0])
        self.lim_min = min(self.u_lim, self.i_lim)
        self.inv_umax = 1.0 / self.u_max
        self.inv_imax = 1.0 / self.i_max
        self._open = not bool(np.all(self.k_c > 0.0))
        self.inv_kc = np.zeros_like(self.k_c) if self._open else 1.0 / self.k_c
        self.lever_scale = np.array([1.0, 1.0, 1.0, 1.0 / lever, 1.0 / lever])
        self.tol = tolerance
        self.counts = {UNMET: 0, REDISTRIBUTED: 0}
        # `fast`'s z and its product (I*, u), reused every cycle: no new array per cycle.
        self._z_buf = bytearray(_Z40.size)
        self._z = np.frombuffer(self._z_buf)
        self._out = np.zeros(20)

    def bounds(self, currents: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(lo, hi) [A] of each coil's reference from its present `currents` (Eq. 24)."""
        base = self.r_hat * currents
        if self._open:
            # A coil with k_c = 0 has no current loop to saturate: only its limit bounds it.
            with np.errstate(divide="ignore", invalid="ignore"):
                up = np.where(self.k_c > 0.0, (self.u_max - base) / self.k_c, np.inf)
                down = np.where(self.k_c > 0.0, (-self.u_max - base) / self.k_c, -np.inf)
        else:
            up = (self.u_max - base) * self.inv_kc
            down = (-self.u_max - base) * self.inv_kc
        lo = np.maximum(currents + down, -self.i_max)
        hi = np.minimum(currents + up, self.i_max)
        # A current already beyond its box (noise at the limit): the box is that point.
        return np.minimum(lo, hi), np.maximum(lo, hi)

    def solve(self, k5: FloatArray, demand: FloatArray, currents: FloatArray) -> Allocation:
        """The references for `demand` (5) with K5 `k5` (5, 10) at the measured pose and the
        coils' present (measured) `currents` (10), and the current loops' voltages: Eq. 23,
        within the box of Eq. 24 (module docstring)."""
        cur = np.asarray(currents, dtype=np.float64)
        want = np.asarray(demand, dtype=np.float64)
        i_ref = _min_norm(k5, self.inv_w, want)
        lo, hi = self.bounds(cur)
        if not ((i_ref < lo) | (i_ref > hi)).any():
            return Allocation(i_ref, want.copy(), self._voltages(i_ref, cur))
        return self._bounded(k5, want, cur, lo, hi)

    def fast(
        self, pp: FloatArray, w: list[float], d: list[float], currents: list[float]
    ) -> tuple[list[float], list[float]] | None:
        """Eq. 23 from the tabulated `pp` (AllocationTable.entry) for the demand `w` (5) at
        the offset `d` (5) from its node, with the coils' `currents` (10): (references,
        voltages) as floats when inside the box of Eq. 24, else None (then `solve`)."""
        # z = (w, d_0 w, ..., d_4 w, I): one product gives I* and u = k_c I* + (r_hat - k_c) I.
        # Written out: a comprehension over 25 products costs twice the list display.
        w0, w1, w2, w3, w4 = w
        d0, d1, d2, d3, d4 = d
        # The doubles go to numpy through struct, into z's buffer (0.7 us for 40, np.array
        # of a list 1.5-1.9; into the buffer, 0.35 us less than a new array of bytes). The
        # count of currents is checked by the packing itself (no len() per cycle).
        try:
            _pack40(
                self._z_buf, 0,
                w0, w1, w2, w3, w4,
                d0 * w0, d0 * w1, d0 * w2, d0 * w3, d0 * w4,
                d1 * w0, d1 * w1, d1 * w2, d1 * w3, d1 * w4,
                d2 * w0, d2 * w1, d2 * w2, d2 * w3, d2 * w4,
                d3 * w0, d3 * w1, d3 * w2, d3 * w3, d3 * w4,
                d4 * w0, d4 * w1, d4 * w2, d4 * w3, d4 * w4,
                *currents,
            )  # fmt: skip
        except struct.error as exc:
            raise ValueError(
                f"the fast allocation takes 10 coil currents, got {len(currents)}"
            ) from exc
        out: list[float] = pp.dot(self._z, out=self._out).tolist()
        i_ref, u = out[:10], out[10:]
        if self.uniform:
            # |v| <= lim for every v, without a call of abs() per element: first all twenty
            # against the smaller limit (two calls where four, and inside it most cycles).
            top, low, lim = max(out), min(out), self.lim_min
            if top <= lim and low >= -lim:
                return i_ref, u
            ul, il = self.u_lim, self.i_lim
            if max(u) <= ul and min(u) >= -ul and max(i_ref) <= il and min(i_ref) >= -il:
                return i_ref, u
            return None
        for uk, ik, um, im in zip(u, i_ref, self.um_list, self.im_list, strict=True):
            if not (-um <= uk <= um and -im <= ik <= im):
                return None
        return i_ref, u

    def _bounded(
        self,
        k5: FloatArray,
        demand: FloatArray,
        currents: FloatArray,
        lo: FloatArray,
        hi: FloatArray,
    ) -> Allocation:
        """Redistribution, then the bounded least squares (module docstring)."""
        n = currents.size
        free = np.ones(n, dtype=bool)
        i_cur = _min_norm(k5, self.inv_w, demand)
        met = False
        for _ in range(n):
            out = (i_cur < lo) | (i_cur > hi)
            out &= free
            if not out.any():
                met = True
                break
            i_cur[out] = np.clip(i_cur[out], lo[out], hi[out])
            free &= ~out
            if int(free.sum()) < demand.size:
                break
            kf = k5[:, free] * self.inv_w[free]
            m = kf @ k5[:, free].T
            if 1.0 / np.linalg.cond(m) < _RCOND:
                break
            rest = demand - k5[:, ~free] @ i_cur[~free]
            i_cur[free] = np.linalg.solve(m, rest) @ kf
        if met:
            self.counts[REDISTRIBUTED] += 1
            return Allocation(i_cur, demand.copy(), self._voltages(i_cur, currents), limited=True)
        s = self.lever_scale
        i_ls = box_least_squares(k5 * s[:, None], demand * s, lo, hi, self.inv_w, i_cur)
        achieved: FloatArray = k5 @ i_ls
        residual: FloatArray = achieved - demand
        unmet = bool(math.sqrt(float(np.sum((residual * s) ** 2))) > self.tol)
        if unmet:
            self.counts[UNMET] += 1
        return Allocation(
            i_ls, achieved, self._voltages(i_ls, currents), residual, unmet=unmet, limited=True
        )

    def _voltages(self, i_ref: FloatArray, currents: FloatArray) -> FloatArray:
        """The current loops' voltages for `i_ref`, within the chopper's limit (a reference
        on its box's edge sits on it, to rounding)."""
        u = self.k_c * (i_ref - currents) + self.r_hat * currents
        out: FloatArray = np.minimum(np.maximum(u, -self.u_max), self.u_max)
        return out


def box_least_squares(
    a: FloatArray,
    b: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    inv_w: FloatArray,
    start: FloatArray | None = None,
) -> FloatArray:
    """argmin |a x - b|^2 + eps sum_k x_k^2 / inv_w_k over lo <= x <= hi (eps = 1e-12 of
    a's scale: the least squares, made unique): a primal active-set method for the
    box-constrained quadratic (Nocedal and Wright, *Numerical Optimization*, 2nd ed.,
    Section 16.5), exact in a finite number of steps; `start` (clipped) is the first iterate."""
    n = a.shape[1]
    h = a.T @ a
    h += np.diag((1e-12 * float(np.trace(h)) / n) / inv_w)
    f = a.T @ b
    x = np.clip(np.zeros(n) if start is None else np.asarray(start, dtype=np.float64), lo, hi)
    fixed = (x <= lo) | (x >= hi)
    for _ in range(8 * n):  # each pass fixes or frees one variable; 8 n is ample
        free = ~fixed
        xf = x.copy()
        if free.any():
            rhs = f[free] - h[np.ix_(free, fixed)] @ x[fixed]
            xf[free] = np.linalg.solve(h[np.ix_(free, free)], rhs)
        step = xf - x
        # The largest move toward xf that stays in the box: a blocking bound becomes active.
        alpha, block = 1.0, -1
        for k in np.flatnonzero(free & (np.abs(step) > 0.0)):
            bound = hi[k] if step[k] > 0.0 else lo[k]
            t = (bound - x[k]) / step[k]
            if t < alpha:
                alpha, block = t, int(k)
        x = x + alpha * step
        if block >= 0:
            x[block] = hi[block] if step[block] > 0.0 else lo[block]
            fixed[block] = True
            continue
        # At the minimiser on the free set: release a bound whose multiplier has the
        # wrong sign (the gradient points into the box), the worst first.
        g = h @ x - f
        wrong = np.where(fixed & (x <= lo), -g, 0.0) + np.where(fixed & (x >= hi), g, 0.0)
        worst = int(np.argmax(wrong))
        if wrong[worst] <= 1e-15 * max(1.0, float(np.abs(f).max())):
            break
        fixed[worst] = False
    out: FloatArray = np.clip(x, lo, hi)
    return out


def _min_norm(k5: FloatArray, inv_w: FloatArray, demand: FloatArray) -> FloatArray:
    """Eq. 23 by least squares (any rank: a singular K5 C^-1 K5^T still gets an answer)."""
    sq = np.sqrt(inv_w)
    sol = np.asarray(np.linalg.lstsq(k5 * sq, demand, rcond=None)[0], dtype=np.float64)
    out: FloatArray = sol * sq
    return out


class AllocationTable:
    """Eq. 23's matrix P and the x pair's gain tabulated on the nodes of `table` (module
    docstring), for the allocation weights 1 / `inv_w` and the current loops' `k_c`,
    `r_hat` (10 each).

    ``entry(node)`` is (PP, gx): PP (2 coils, 30 + coils) maps z = (w, d_0 w, ..., d_4 w, I)
    to (I*, u): I* = P_big (w, d_0 w, ...), P_big = [P(g), dP/dp_0, ..., dP/dp_4], so that
    I* = P(p) w, and u = k_c I* + (r_hat - k_c) I, the current loops' voltages; gx the six
    floats [g_x(g), dg_x/dp_j] of K5[x, 0] + K5[x, 9] (the x pair's force per ampere, the x
    demand's scale)."""

    __slots__ = ("_entry", "_node", "entries", "inv_w", "k_c", "r_k", "table")

    def __init__(
        self, table: WrenchTable, inv_w: FloatArray, k_c: FloatArray, r_hat: FloatArray
    ) -> None:
        self.table = table
        self.inv_w = np.asarray(inv_w, dtype=np.float64)
        self.k_c = np.asarray(k_c, dtype=np.float64)
        self.r_k = np.asarray(r_hat, dtype=np.float64) - self.k_c
        self._node: Node | None = None
        self._entry: tuple[FloatArray, list[float]] = (np.zeros((0, 0)), [])
        self.entries: dict[tuple[int, int, int, int, int], tuple[FloatArray, list[float]]] = {}

    def entry(self, node: Node) -> tuple[FloatArray, list[float]]:
        """(PP, gx) of `node` (computed on first use)."""
        if node is self._node:  # the same node as the last cycle's: most cycles
            return self._entry
        e = self.entries.get(node.key)
        if e is None:
            e = self.entries[node.key] = self._make(node)
        self._node = node
        self._entry = e
        return e

    def _make(self, node: Node) -> tuple[FloatArray, list[float]]:
        coils = self.inv_w.size
        k = node.k5.reshape(5, coils)
        dk = node.dk5.reshape(5, 5, coils)
        c = self.inv_w
        kc = k * c
        m_inv = np.linalg.inv(kc @ k.T)
        p = kc.T @ m_inv  # (coils, 5)
        blocks = [p]
        for j in range(5):
            dkj = dk[j]
            dm = dkj * c @ k.T + kc @ dkj.T
            blocks.append((dkj * c).T @ m_inv - p @ dm @ m_inv)
        last = coils - 1
        gx = [float(k[0, 0] + k[0, last])] + [float(dk[j, 0, 0] + dk[j, 0, last]) for j in range(5)]
        big = np.hstack(blocks)  # (coils, 30)
        pp = np.zeros((2 * coils, big.shape[1] + coils))
        pp[:coils, : big.shape[1]] = big
        pp[coils:, : big.shape[1]] = self.k_c[:, None] * big
        pp[coils:, big.shape[1] :] = np.diag(self.r_k)
        return pp, gx
