"""The balance: the measured aerodynamic force from the disturbance estimate stream.

The estimator's f_d_hat (Eq. 24 for the TD chain, -m z3 for the LESO) is the balance
reading at the control rate. A tunnel records it at a lower rate, so it is low-passed by
a linear-phase FIR (Kaiser window, `stopband_db` from half the output rate up, so
nothing above the output's Nyquist frequency folds back) and decimated by evaluating that
FIR only at the kept samples (a polyphase decimator). The FIR delays every frequency by
the same (N - 1) / 2 samples: each output is stamped with the time it refers to, the
newest sample's time minus that delay, so a recorded force lines up with the state.

Outputs are taken at absolute sample indices that are multiples of the decimation
factor, so a replay or a lockstep run decimates at the same instants. A sample index
that repeats or goes back is dropped and counted; a jump of up to `max_bridge` is
bridged by a straight line to the new sample (a real-time estimator on a loaded machine
skips samples), a longer one marks the missing samples bad. An invalid estimate (the
estimator held its state: a current came late) is no measurement of its instant either,
so it is bridged as a lost sample, and only a longer run of them is bad. Every output
instant gives one reading, even one that falls in a bridged gap. A reading whose filter
span holds a bad sample (a long invalid run, a model outside the coil gap, an unbridged
gap) is withheld and counted, never published as a measurement; one whose span saw the
coil voltage saturated is published and flagged, since the estimate then relies on the
model beyond its authority.

The span, its sequencing, bridging and counts are the ones the 6-DOF balance uses too
(msbs.balance.span); this module holds the columns and the reading (Eq. 11).

The noise figure (`noise_std`, the node's `noise_std_N` and `noise_pct_fs`) is taken on
the residual of the last second of readings after the load: a straight line per fifth of
the second taken out, the median of the five residual variances; a step of the load is
no noise.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from msbs.balance.span import Span
from msbs.params import ParamError, Value
from msbs.plant.calibration import Calibration, load


@dataclass(frozen=True)
class AntiAlias:
    """The decimating FIR: `taps` at `fs`, keep every `factor`-th output."""

    fs: float
    factor: int
    taps: np.ndarray
    bandwidth: float

    def response_db(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Gain of the FIR at `f_hz` [dB]."""
        from scipy.signal import freqz

        _, h = freqz(self.taps, worN=np.atleast_1d(np.asarray(f_hz, dtype=float)), fs=self.fs)
        db: np.ndarray = 20.0 * np.log10(np.maximum(np.abs(h), 1e-300))  # h: scipy, untyped
        return db

    def minus_3db_hz(self) -> float:
        """The -3 dB frequency of the FIR alone (computed once: a 20001-point freqz
        took ~0.15 s of the node's 1 Hz report on a loaded machine)."""
        return self._minus_3db_hz

    @cached_property
    def _minus_3db_hz(self) -> float:
        f = np.linspace(0.0, self.fs / 2.0, 20001)
        below = np.flatnonzero(self.response_db(f) < -3.0103)
        return float(f[below[0]]) if below.size else self.fs / 2.0


def rates(control_period: float, output_rate: float, bandwidth: float) -> tuple[float, int, float]:
    """(fs [Hz], the decimation factor, the stop band's edge [Hz]) of an anti-alias FIR,
    with a ParamError naming what is wrong: an output rate that does not divide the
    control rate by a whole number, or a bandwidth not below half the output rate."""
    fs = 1.0 / control_period
    ratio = fs / output_rate
    factor = round(ratio)
    if factor < 1 or abs(ratio - factor) > 1e-6 * ratio:
        raise ParamError(
            f"output_rate={output_rate:g} Hz must divide the control rate "
            f"{fs:g} Hz by a whole number (e.g. {fs / max(factor, 1):g} Hz)"
        )
    stop = min(output_rate, fs) / 2.0
    if not bandwidth < stop:
        raise ParamError(
            f"bandwidth={bandwidth:g} Hz must lie below half the output rate "
            f"({stop:g} Hz), or the decimation aliases"
        )
    return fs, factor, stop


def design(
    control_period: float, output_rate: float, bandwidth: float, stopband_db: float
) -> AntiAlias:
    """Kaiser-window FIR: pass band to `bandwidth`, stop band from output_rate / 2."""
    from scipy.signal import firwin, kaiserord

    fs, factor, stop = rates(control_period, output_rate, bandwidth)
    numtaps, beta = kaiserord(stopband_db, (stop - bandwidth) / (fs / 2.0))
    numtaps |= 1  # odd: a whole-sample delay, so each output refers to one sample's time
    taps = firwin(numtaps, (bandwidth + stop) / 2.0, window=("kaiser", beta), fs=fs)
    return AntiAlias(fs, factor, np.asarray(taps, dtype=float), bandwidth)


@dataclass(slots=True)
class Output:
    """One balance reading."""

    sample: int  # index of the newest input sample in the filter span
    t_ref: float  # time the value refers to, relative to sample 0 [s]
    force: float  # axial aerodynamic force, positive towards coil 0 (along f_d) [N]
    valid: bool  # no bad sample in the span
    saturated: bool  # the coil voltage saturated within the span
    in_calibrated_range: bool  # the model stayed within the calibrated positions


# The noise is measured on this many segments of the last second of readings (0.2 s
# each), their median taken: a square load's step falls in at most two of five, so the
# median is a segment without one; a segment is still long enough (40 readings at the
# default 200 Hz) that its line takes out only the load, below ~5 Hz.
NOISE_SEGMENTS = 5

# A sample's marks in the span (bits): the coil voltage saturated; the model outside the
# calibrated positions.
SATURATED, OUTSIDE = 1, 2


class Balance(Span[Output]):
    """Streaming anti-alias filter, decimator and quality counts (no rclpy); the span's
    sequencing, bridging and counts are msbs.balance.span's."""

    def __init__(self, p: Mapping[str, Value]) -> None:
        self.dt = dt = float(p["control_period"])
        self.filter = design(
            dt, float(p["output_rate"]), float(p["bandwidth"]), float(p["stopband_db"])
        )
        self.method = str(p["method"])
        self.mass = float(p["mass"])
        self.full_scale = float(p["full_scale"])
        self.x_hi = float(p["coil_distance"]) if p["coil_mode"] != "single" else math.inf
        path = str(p.get("calibration_file", "") or "")
        self.calibration: Calibration | None = load(path, p) if path else None
        h = self.filter.taps
        # Both terms through one FIR: the force taps padded by a zero each side, so they
        # share the delay (N + 1) / 2 of the FIR's second difference (the acceleration).
        self.delay_samples = (len(h) + 1) / 2.0
        self._h = np.concatenate(([0.0], h, [0.0]))[::-1].copy()  # oldest sample first
        self._d2 = (np.convolve(h, [1.0, -2.0, 1.0]) / (dt * dt))[::-1].copy()
        # Columns f_d_hat or F_em_hat (by method) and the estimator position, each one
        # contiguous vector per span ("F"), as the two dot products read them.
        max_bridge = round(float(p["max_bridge"]) / dt)
        super().__init__(len(self._h), self.filter.factor, max_bridge, 2, order="F")
        self.saturated_samples = 0
        self.in_gap = False  # of the newest sample
        self.valid = False
        self.calibration_ok = True  # the newest reading's span stayed in the calibrated range
        self.recent: deque[float] = deque(maxlen=max(round(float(p["output_rate"])), 2))

    @property
    def delay_s(self) -> float:
        """Age of the instant a reading refers to when it is computed [s]."""
        return self.delay_samples * self.dt

    def _reading(self, k: int, s: slice, ok: bool) -> Output:
        """The reading at output instant k (the span `s` ends at sample k)."""
        force = float(self._h @ self._values[s, 0])
        if self.method == "inverse":
            force -= self.mass * float(self._d2 @ self._values[s, 1])  # f_d = F_em - m x'' (Eq. 11)
        out = Output(
            k,
            (k - self.delay_samples) * self.dt,
            force,
            ok,
            self._marked(s, SATURATED),
            not self._marked(s, OUTSIDE),
        )
        self.calibration_ok = out.in_calibrated_range
        if ok:
            self.recent.append(force)
        return out

    def push(
        self,
        k: int,
        f_hat: float,
        em_force: float,
        position: float,
        valid: bool,
        saturated: bool = False,
    ) -> list[Output]:
        """Take estimate sample k (its f_d_hat, F_em_hat and position); returns the readings
        whose output instants this sample completes, oldest first: usually none or one,
        more when it ends a bridged gap, none while it is held (below).

        An invalid estimate (`valid` false or a non-finite value) is the estimator holding
        its state, not a measurement of sample k: it is treated as a lost sample, bridged
        when the next valid one comes within `max_bridge`, bad once the run is longer. A
        model out of the coil gap is a bad sample. Every output instant after the first
        full span yields one reading, published (`valid`) or withheld, and is counted in
        `outputs` or `withheld`: none is ever skipped silently."""
        if not self._sequenced(k):
            return []
        f = em_force if self.method == "inverse" else f_hat
        finite = math.isfinite(f) and math.isfinite(position)
        self.in_gap = in_gap = 0.0 < position < self.x_hi
        self.valid = valid
        if not (valid and finite):
            if self._holds(k):
                return []  # held: the next valid sample bridges it
            self.saturated_samples += saturated
            return self._mark_bad(k, SATURATED if saturated else 0)
        bad = not in_gap
        if bad:
            self.bad_samples += 1
            f, position = self.last  # a model out of the gap is not measured
        cal = self.calibration
        outside = cal is not None and not (cal.x_range[0] <= position <= cal.x_range[1])
        self.saturated_samples += saturated
        marks = (SATURATED if saturated else 0) | (OUTSIDE if outside else 0)
        return self._measured(k, (f, position), bad, marks)

    def noise_std(self) -> float:
        """The measurement noise of the last second of readings [N], on the residual
        after the load (`residual_noise` of `recent`): a load step, or any change of the
        load, raises the one or two segments it falls in, not the median, so a square
        load reads as its noise (issue 25: the std of the whole second read the 0.3 N
        step as 37 % of full scale). NaN with fewer than 3 readings."""
        return residual_noise(np.fromiter(self.recent, float))


def residual_noise(r: np.ndarray) -> float:
    """The noise of the readings `r` (oldest first) on the residual after the load: the
    newest readings cut into NOISE_SEGMENTS segments, each one's straight line (its
    load's level and slope) taken out, the root of the median of their residual
    variances; NaN with fewer than 3 readings. The 6-DOF balance uses it per axis."""
    segments = min(NOISE_SEGMENTS, r.size // 3)  # a line through 3 leaves 1 dof
    if segments < 1:
        return math.nan
    m = r.size // segments
    y = r[r.size - segments * m :].reshape(segments, m)  # the newest readings
    t = np.arange(m) - (m - 1) / 2.0
    y = y - y.mean(axis=1, keepdims=True)
    res = y - np.outer(y @ t / float(t @ t), t)
    var = np.sum(res * res, axis=1) / (m - 2)  # unbiased: two parameters fitted
    return float(math.sqrt(float(np.median(var))))


def run(
    p: Mapping[str, Value],
    f_hat: np.ndarray,
    em_force: np.ndarray,
    position: np.ndarray,
    valid: np.ndarray | None = None,
    saturated: np.ndarray | None = None,
) -> tuple[Balance, list[Output]]:
    """The balance over a whole recorded estimate stream (samples 0..n-1)."""
    bal = Balance(p)
    n = len(f_hat)
    ok = np.ones(n, dtype=bool) if valid is None else valid
    sat = np.zeros(n, dtype=bool) if saturated is None else saturated
    outs: list[Output] = []
    for k in range(n):
        outs += bal.push(
            k, float(f_hat[k]), float(em_force[k]), float(position[k]), bool(ok[k]), bool(sat[k])
        )
    return bal, outs
