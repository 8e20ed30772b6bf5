"""Force-law calibration: g(x) fitted to known static loads, as a tunnel calibrates a balance.

At rest (x'' = 0) Eq. 11 gives f_d = g(x) I, so a known load F held at position x with
the coil current I it takes measures g(x) = F / I. `fit_points` fits

    F = r(x) g_model(x) I + c I^2,     r(x) = c0 + c1 (x - x_ref) + c2 (x - x_ref)^2

by linear least squares over every (x, I, F) point: r(x) corrects the model's shape
(Eq. 9 with the coil pair) and c tests a dependence on current that Eq. 9 does not have
(reported with its confidence interval; the calibrated law applies g(x) only).
`save` writes the result as YAML; `load` reads it back and refuses, naming the problem, a
missing file, a file that is not a calibration, a value that is not finite or a model
that is not the one the loading node carries. `force_law(model, calibration_file)` is
what the estimator calls at start-up: the calibrated law when a file is given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from msbs.params import MODEL_PARAMS, ParamError
from msbs.plant.force import ForceLaw, PlantModel

FORMAT = "msbs-calibration"
VERSION = 1
# Model parameters that fix g_model's shape: a calibration of another geometry is refused.
SHAPE_PARAMS = tuple(n for n in MODEL_PARAMS.names() if n != "mass")


class CalibrationError(ParamError):
    """A calibration file that cannot be used; the message names the file and the problem."""


@dataclass
class Calibration:
    """The fitted force law and what it was fitted from."""

    model: dict[str, object]  # SHAPE_PARAMS values of g_model
    x_ref: float
    correction: list[float]  # c0, c1, c2 of r(x)
    correction_ci: list[float]  # 95 % half-widths
    current_quadratic: float  # c [N/A^2]
    current_quadratic_ci: float
    current_fitted: bool  # False: too few load levels to tell a current term
    x_range: tuple[float, float]
    residual_rms: float  # [N]
    points: list[tuple[float, float, float]] = field(default_factory=list)  # x, I, F
    source: str = ""
    preset: str = ""

    def ratio(self, x: float) -> float:
        """The correction r(x) = c0 + c1 (x - x_ref) + c2 (x - x_ref)^2 of the model's g(x)."""
        d = x - self.x_ref
        c = self.correction
        return c[0] + c[1] * d + c[2] * d * d


class CalibratedLaw(ForceLaw):
    """g(x) = r(x) g_model(x): the model's Eq. 9 shape corrected by the calibration."""

    __slots__ = ("cal",)

    def __init__(self, model: PlantModel, cal: Calibration) -> None:
        super().__init__(model)
        self.cal = cal

    def gain(self, x: float) -> float:
        """g(x) = r(x) g_model(x) [N/A]: the model's gain times the calibration's
        correction."""
        return super().gain(x) * self.cal.ratio(x)


def force_law(model: PlantModel, calibration_file: str = "") -> ForceLaw:
    """The model's force law, or the one calibrated by `calibration_file` (a file written
    by `save` for this model; CalibrationError names what is wrong with it)."""
    if not calibration_file:
        return ForceLaw(model)
    return CalibratedLaw(model, load(calibration_file, model.values()))


def fit_points(
    points: Sequence[tuple[float, float, float]],
    p: Mapping[str, object],
    x_ref: float | None = None,
    degree: int | None = None,
) -> Calibration:
    """Least-squares fit of r(x) and c to (x [m], I [A], F [N]) static points.

    `degree` of r(x) defaults to the number of distinct loaded positions - 1, at most 2."""
    arr = np.asarray(points, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) < 3:
        raise CalibrationError(f"calibration needs at least 3 (x, I, F) points, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise CalibrationError("calibration points contain a non-finite value")
    x, i, f = arr.T
    # Positions to the millimetre, of the points that carry a load (I = 0 tells nothing).
    n_pos = len(np.unique(np.round(x[np.abs(i) >= 0.5], 3)))
    deg = min(2, n_pos - 1) if degree is None else degree
    if not 0 <= deg <= 2 or deg > n_pos - 1:
        raise CalibrationError(
            f"a degree-{deg} g(x) correction needs at least {deg + 1} positions, got {n_pos}"
        )
    law = ForceLaw(PlantModel.from_values(p))
    xr = float(np.mean(x)) if x_ref is None else float(x_ref)
    gi = np.array([law.gain(v) for v in x]) * i
    cols = [gi * (x - xr) ** k for k in range(deg + 1)]
    # The current term needs two load levels besides zero; with fewer it is not fitted.
    levels = np.unique(np.round(i[np.abs(i) >= 0.5] / 0.5))  # currents to 0.5 A
    current_fitted = len(levels) >= 2
    a = np.column_stack([*cols, i * i] if current_fitted else cols)
    coef, *_ = np.linalg.lstsq(a, f, rcond=None)
    resid = f - a @ coef
    dof = max(len(f) - a.shape[1], 1)
    s2 = float(resid @ resid) / dof
    cov = s2 * np.linalg.pinv(a.T @ a)
    from scipy.stats import t as student

    half = student.ppf(0.975, dof) * np.sqrt(np.diag(cov))
    corr = [float(v) for v in coef[: deg + 1]] + [0.0] * (2 - deg)
    corr_ci = [float(v) for v in half[: deg + 1]] + [0.0] * (2 - deg)
    return Calibration(
        model={n: p[n] for n in SHAPE_PARAMS},
        x_ref=xr,
        correction=corr,
        correction_ci=corr_ci,
        current_quadratic=float(coef[-1]) if current_fitted else 0.0,
        current_quadratic_ci=float(half[-1]) if current_fitted else 0.0,
        current_fitted=bool(current_fitted),
        x_range=(float(x.min()), float(x.max())),
        residual_rms=math.sqrt(float(resid @ resid) / len(f)),
        points=[(float(a_), float(b), float(c)) for a_, b, c in arr],
    )


def save(cal: Calibration, path: str | Path) -> Path:
    """Write `cal` as a calibration YAML file at `path` (the format `load` reads); the path."""
    import yaml

    path = Path(path)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "preset": cal.preset,
        "source": cal.source,
        "law": "g(x) = g_model(x) * (c0 + c1 (x - x_ref) + c2 (x - x_ref)^2)",
        "model": {k: v for k, v in cal.model.items()},
        "x_ref_m": cal.x_ref,
        "correction": cal.correction,
        "correction_ci95": cal.correction_ci,
        "current_quadratic_N_per_A2": cal.current_quadratic,
        "current_quadratic_ci95": cal.current_quadratic_ci,
        "current_fitted": cal.current_fitted,
        "x_range_m": list(cal.x_range),
        "residual_rms_N": cal.residual_rms,
        "points": [{"x_m": x, "current_A": i, "force_N": f} for x, i, f in cal.points],
    }
    path.write_text(
        "# msbs force-law calibration (msbs calibrate)\n" + yaml.safe_dump(doc, sort_keys=False)
    )
    return path


def load(path: str | Path, p: Mapping[str, object] | None = None) -> Calibration:
    """Read a calibration; with `p`, also refuse one made for another coil/rod model."""
    import yaml

    where = f"calibration_file={str(path)!r}"
    path = Path(path)
    if not path.is_file():
        raise CalibrationError(f"{where}: no such file")
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise CalibrationError(f"{where}: not readable as YAML ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"{where}: not an msbs calibration (format: {FORMAT} missing)")
    if doc.get("version") != VERSION:
        raise CalibrationError(
            f"{where}: version {doc.get('version')!r}, this msbs reads version {VERSION}"
        )

    def number(key: str, v: object) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise CalibrationError(f"{where}: {key}={v!r} is not a finite number")
        return float(v)

    def numbers(key: str, n: int) -> list[float]:
        v = doc.get(key)
        if not isinstance(v, list) or len(v) != n:
            raise CalibrationError(f"{where}: {key} must be a list of {n} numbers, got {v!r}")
        return [number(key, e) for e in v]

    model = doc.get("model")
    if not isinstance(model, dict) or set(model) != set(SHAPE_PARAMS):
        raise CalibrationError(f"{where}: model must give {', '.join(SHAPE_PARAMS)}")
    if p is not None:
        differ = [f"{n} {model[n]!r} (node: {p[n]!r})" for n in SHAPE_PARAMS if model[n] != p[n]]
        if differ:
            raise CalibrationError(f"{where}: made for another model: {'; '.join(differ)}")
    for k in ("x_ref_m", "current_quadratic_N_per_A2", "residual_rms_N"):
        number(k, doc.get(k))
    corr = numbers("correction", 3)
    lo, hi = numbers("x_range_m", 2)
    cal = Calibration(
        model=dict(model),
        x_ref=float(doc["x_ref_m"]),
        correction=corr,
        correction_ci=numbers("correction_ci95", 3),
        current_quadratic=float(doc["current_quadratic_N_per_A2"]),
        current_quadratic_ci=number("current_quadratic_ci95", doc.get("current_quadratic_ci95")),
        current_fitted=bool(doc.get("current_fitted", True)),
        x_range=(lo, hi),
        residual_rms=float(doc["residual_rms_N"]),
        source=str(doc.get("source", "")),
        preset=str(doc.get("preset", "")),
    )
    if not lo <= hi:
        raise CalibrationError(f"{where}: x_range_m {lo} > {hi}")
    # A correction that flips g's sign or scales it beyond 2x is not a calibration of
    # this rig's coils: the estimator would turn its output upside down.
    for x in (lo, hi, cal.x_ref):
        r = cal.ratio(x)
        if not 0.5 <= r <= 2.0:
            raise CalibrationError(
                f"{where}: correction r({x:.4g} m) = {r:.4g} is outside "
                "[0.5, 2]: not a calibration of this model"
            )
    return cal
