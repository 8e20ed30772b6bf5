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


def design(
    control_period: float, output_rate: float, bandwidth: float, stopband_db: float
) -> AntiAlias:
    """Kaiser-window FIR: pass band to `bandwidth`, stop band from output_rate / 2."""
    from scipy.signal import firwin, kaiserord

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


class Balance:
    """Streaming anti-alias filter, decimator and quality counts (no rclpy)."""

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
        n = self.n = len(self._h)
        # Each sample is written twice, at i and i + n, so the span is one slice.
        self._f = np.zeros(2 * n)  # f_d_hat or F_em_hat, by method
        self._x = np.zeros(2 * n)  # estimator position
        self._bad = np.zeros(2 * n, dtype=bool)
        self._sat = np.zeros(2 * n, dtype=bool)
        self._out = np.zeros(2 * n, dtype=bool)  # outside the calibrated range
        self._i = 0
        self.filled = 0  # samples in the buffer since the start
        self.last_k = -1  # the newest sample written to the span
        self.seen_k = -1  # the newest sample received (written, or held invalid)
        self._bad_run = False  # the newest written sample was bad (a run is counted once)
        self.last = (0.0, 0.0)
        self.received = 0
        self.dropped = 0  # repeated or out-of-order sample indices
        self.gap_samples = 0  # samples never received (bridged or not)
        self.long_gaps = 0  # gaps too long to bridge
        self.max_bridge = round(float(p["max_bridge"]) / dt)
        self.bad_samples = 0  # invalid (held or bridged) or out-of-gap estimates
        self.saturated_samples = 0
        self.outputs = 0
        self.withheld = 0
        self.in_gap = False  # of the newest sample
        self.valid = False
        self.calibration_ok = True  # the newest reading's span stayed in the calibrated range
        self.recent: deque[float] = deque(maxlen=max(round(float(p["output_rate"])), 2))

    @property
    def delay_s(self) -> float:
        """Age of the instant a reading refers to when it is computed [s]."""
        return self.delay_samples * self.dt

    def _put(
        self, k: int, f: float, x: float, bad: bool, sat: bool, outside: bool, outs: list[Output]
    ) -> None:
        """Write sample k to the span; append the reading when k is an output instant."""
        i, n = self._i, self.n
        self._f[i] = self._f[i + n] = f
        self._x[i] = self._x[i + n] = x
        self._bad[i] = self._bad[i + n] = bad
        self._sat[i] = self._sat[i + n] = sat
        self._out[i] = self._out[i + n] = outside
        self._i = (i + 1) % n
        self.filled += 1
        if k % self.filter.factor == 0 and self.filled >= n:
            outs.append(self._read(k))

    def _read(self, k: int) -> Output:
        """The reading at output instant k (the span ends at sample k), counted."""
        s = slice(self._i, self._i + self.n)
        force = float(self._h @ self._f[s])
        if self.method == "inverse":
            force -= self.mass * float(self._d2 @ self._x[s])  # f_d = F_em - m x'' (Eq. 11)
        ok = not self._bad[s].any()
        out = Output(
            k,
            (k - self.delay_samples) * self.dt,
            force,
            ok,
            bool(self._sat[s].any()),
            not self._out[s].any(),
        )
        self.calibration_ok = out.in_calibrated_range
        if ok:
            self.outputs += 1
            self.recent.append(force)
        else:
            self.withheld += 1
        return out

    def _fill(self, k: int, f: float, x: float, usable: bool, outs: list[Output]) -> None:
        """Samples last_k+1 .. k-1, not received or held invalid: a straight line from the
        last sample to (f, x) when `usable`, else bad. A gap longer than the span writes only
        its last n samples; the readings before those are withheld (counted, not returned)."""
        missing = k - self.last_k - 1
        if self.last_k < 0 or missing <= 0:  # nothing before the first sample to bridge
            return
        (f0, x0), n = self.last, missing + 1
        first = max(missing - self.n, 0) + 1  # the first of the gap's samples written
        if first > 1:  # the unwritten head of the gap: only its readings' count
            k0, k1, f0_filled = self.last_k + 1, self.last_k + first - 1, self.filled
            self.filled += k1 - k0 + 1
            lo = max(k0, k0 - 1 + self.n - f0_filled)  # instants with a full span
            if lo <= k1:
                factor = self.filter.factor
                self.withheld += k1 // factor - (lo - 1) // factor
        for j in range(first, missing + 1):
            a = j / n
            kj = self.last_k + j
            if usable:
                self._put(kj, f0 + a * (f - f0), x0 + a * (x - x0), False, False, False, outs)
            else:
                self._put(kj, f0, x0, True, False, False, outs)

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
        if k <= self.seen_k:
            self.dropped += 1
            return []
        self.received += 1
        if self.seen_k >= 0 and k > self.seen_k + 1:
            self.gap_samples += k - self.seen_k - 1  # never received
        self.seen_k = k
        f = em_force if self.method == "inverse" else f_hat
        finite = math.isfinite(f) and math.isfinite(position)
        self.in_gap = in_gap = 0.0 < position < self.x_hi
        self.valid = valid
        outs: list[Output] = []
        if not (valid and finite):
            self.bad_samples += 1
            if self.last_k >= 0 and not self._bad_run and k - self.last_k <= self.max_bridge:
                return outs  # held: the next valid sample bridges it
            # Too long a run to bridge (or nothing to bridge from yet): bad from here on.
            if self.last_k >= 0 and not self._bad_run:
                self.long_gaps += 1
            self._bad_run = True
            self._fill(k, *self.last, False, outs)
            self._put(k, *self.last, True, saturated, False, outs)
            self.saturated_samples += saturated
            self.last_k = k
            return outs
        long_gap = self.last_k >= 0 and k - self.last_k - 1 > self.max_bridge
        if long_gap and not self._bad_run:
            self.long_gaps += 1
        bad = not in_gap
        if bad:
            self.bad_samples += 1
            f, position = self.last  # a model out of the gap is not measured
        self._fill(k, f, position, not (long_gap or bad), outs)
        cal = self.calibration
        outside = cal is not None and not (cal.x_range[0] <= position <= cal.x_range[1])
        self.saturated_samples += saturated
        self._put(k, f, position, bad, saturated, outside, outs)
        self._bad_run = bad
        self.last_k = k
        self.last = (f, position)
        return outs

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
