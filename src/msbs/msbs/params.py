"""One definition of every tunable: name, unit, default per preset, allowed range.

The core classes read their values from these specs and the ROS nodes declare their
parameters from the same specs, so the two can never disagree. Each package owns the
specs of its own block (plant and sensors here, estimator and controller in theirs);
`msbs.params` holds the shared machinery and the preset names.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
import typing
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar, Self, SupportsFloat

PRESETS: tuple[str, ...] = ("paper-sim", "rig")
DEFAULT_PRESET = "paper-sim"

Value = float | int | bool | str


class ParamError(ValueError):
    """A parameter name or value that the core refuses; the message names both."""


@dataclass(frozen=True)
class ParamSpec:
    """A single parameter. `default` may be one value or one value per preset."""

    name: str
    unit: str
    description: str
    default: Value | Mapping[str, Value]
    lo: float | None = None
    hi: float | None = None
    choices: tuple[str, ...] = ()

    @cached_property
    def kind(self) -> type:
        """The value's type (float, int, bool or str), that of the default."""
        d = self.default
        sample = next(iter(d.values())) if isinstance(d, Mapping) else d
        return type(sample)

    def default_for(self, preset: str) -> Value:
        """The default of `preset` (ParamError for an unknown preset)."""
        check_preset(preset)
        if isinstance(self.default, Mapping):
            return self.default[preset]
        return self.default

    def range_text(self) -> str:
        """What is allowed, as error messages and docs say it: "[lo, hi] unit", ..."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "any text"
        return f"[{self.lo:g}, {self.hi:g}] {self.unit}".rstrip()

    def check(self, value: object) -> Value:
        """Return `value` coerced to the spec's type, or raise ParamError naming the range."""
        return self._convert(value, ranged=True)

    def coerce(self, value: object) -> Value:
        """`value` as the spec's type (a number, a whole number, a flag, one of the
        choices), without the range check: for values a table has already resolved, and
        for what-ifs past a range on purpose. ParamError names a value of the wrong kind."""
        return self._convert(value, ranged=False)

    def _out_of_range(self, value: object) -> ParamError:
        return ParamError(f"{self.name}={value!r} is out of range: allowed {self.range_text()}")

    def _convert(self, value: object, ranged: bool) -> Value:
        kind = self.kind
        if kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
                return value.lower() in ("true", "1")
            raise self._out_of_range(value)
        if kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise self._out_of_range(value)
            return value
        if isinstance(value, bool):
            raise self._out_of_range(value)
        try:
            # The plain types first: the protocol check is slow (the stability check
            # converts ~60 values per call on the loop's thread).
            if isinstance(value, float | int | str) or isinstance(value, SupportsFloat):
                num = float(value)
            else:
                raise TypeError
        except (TypeError, ValueError):
            # Say what is wrong with the value itself, not that it is outside the range.
            raise ParamError(
                f"{self.name}={value!r} is not a number: allowed {self.range_text()}"
            ) from None
        if not math.isfinite(num):
            raise self._out_of_range(value)
        if ranged and (
            (self.lo is not None and num < self.lo) or (self.hi is not None and num > self.hi)
        ):
            raise self._out_of_range(value)
        if kind is int:
            if num != int(num):
                raise ParamError(
                    f"{self.name}={value!r} is not a whole number: allowed {self.range_text()}"
                )
            return int(num)
        return num


@dataclass
class ParamTable:
    """An ordered set of specs with lookup and bulk validation."""

    specs: tuple[ParamSpec, ...]
    _by_name: dict[str, ParamSpec] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._by_name = {s.name: s for s in self.specs}
        if len(self._by_name) != len(self.specs):
            raise ValueError("duplicate parameter names in table")

    def __iter__(self) -> Iterator[ParamSpec]:
        return iter(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> ParamSpec:
        try:
            return self._by_name[name]
        except KeyError:
            known = ", ".join(sorted(self._by_name))
            raise ParamError(
                f"unknown parameter {name!r}{did_you_mean(name, self._by_name)}; known: {known}"
            ) from None

    def names(self) -> list[str]:
        """The parameter names, in the table's order."""
        return [s.name for s in self.specs]

    def defaults(self, preset: str) -> dict[str, Value]:
        """Every parameter's default for `preset`."""
        return {s.name: s.default_for(preset) for s in self.specs}

    def resolve(
        self, preset: str, overrides: Mapping[str, object] | None = None
    ) -> dict[str, Value]:
        """Defaults of `preset` with validated overrides applied."""
        values = self.defaults(preset)
        for name, value in (overrides or {}).items():
            values[name] = self[name].check(value)
        return values

    def case(
        self,
        preset: str,
        names: Mapping[str, str],
        chosen: Mapping[str, object],
        overrides: Mapping[str, object] | None = None,
    ) -> dict[str, object]:
        """A named case's values: `chosen` (what its scenario and controller set, each one
        value or one per preset) over the defaults of `preset`, validated `overrides` over
        both, then `names` (preset, scenario, controller) as values of their own."""
        picked = {k: v[preset] if isinstance(v, Mapping) else v for k, v in chosen.items()}
        picked.update(overrides or {})
        values: dict[str, object] = {**self.resolve(preset, picked)}
        values.update(names)
        return values

    def __add__(self, other: ParamTable) -> ParamTable:
        return ParamTable(self.specs + other.specs)

    @staticmethod
    def union(*tables: ParamTable) -> ParamTable:
        """All specs of `tables`, each once (tables share the plant-model specs)."""
        seen: dict[str, ParamSpec] = {}
        for table in tables:
            for s in table:
                if seen.setdefault(s.name, s) is not s:
                    raise ValueError(f"two different specs named {s.name!r}")
        return ParamTable(tuple(seen.values()))

    def subset(self, names: Iterable[str]) -> ParamTable:
        """The table of these specs only (the same spec objects), in the order given."""
        return ParamTable(tuple(self[n] for n in names))


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """The text ` (did you mean a or b?)` naming the known names close to a mistyped
    `name`, or "" when none is close."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(close)}?)" if close else ""


def check_preset(preset: str) -> str:
    """`preset` if it is known, else ParamError naming the known ones."""
    if preset not in PRESETS:
        raise ParamError(f"preset={preset!r} is unknown: allowed one of {', '.join(PRESETS)}")
    return preset


def parse_assignment(text: str) -> tuple[str, str]:
    """Split a command-line `name=value`."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ParamError(f"expected name=value, got {text!r}")
    return name.strip(), value.strip()


def number(value: object, name: str = "") -> float:
    """A resolved numeric value as a float. Values held as `object` (a resolved settings
    dict, a metrics row) are checked once here; anything that is not a real number (numpy's
    included; a flag, a text, None for a metric with no data) is a ParamError naming
    `name`."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        what = f"{name}: " if name else ""
        raise ParamError(f"{what}expected a number, got {value!r}")
    return float(value)


def spec(
    name: str,
    unit: str,
    default: Value | Mapping[str, Value],
    lo: float | None,
    hi: float | None,
    description: str,
    choices: tuple[str, ...] = (),
) -> ParamSpec:
    """A ParamSpec in the tables' column order: name, unit, default, range, text."""
    return ParamSpec(name, unit, description, default, lo, hi, choices)


class Settings:
    """Base of the cores' typed, frozen value objects, built from a ParamTable.

    A subclass is a ``@dataclass(frozen=True, slots=True)`` whose fields are named after
    parameters of its ``TABLE`` and typed as their specs (float, int, bool or str); a
    field typed with another Settings class holds that block, built from the same values
    (a controller's settings hold its plant model). Names, units, defaults and ranges stay
    in the table, the one definition of each parameter:

    - ``from_table(preset, overrides)``: the preset's defaults with checked overrides (a
      name the object does not hold is refused), as a control engineer builds one;
    - ``from_values(values)``: the fields picked from values a node or a run has already
      resolved (any superset); each is converted to its spec's type, a missing name or a
      value of the wrong kind is refused, the range is not checked again (so a what-if past
      a range stays possible, as does ``dataclasses.replace``);
    - ``values()``: the flat ``name -> value`` mapping back; ``with_values(**changes)``: a
      copy with changes checked against their specs' ranges.
    """

    __slots__ = ()
    TABLE: ClassVar[ParamTable]

    @classmethod
    def from_table(
        cls, preset: str = DEFAULT_PRESET, overrides: Mapping[str, object] | None = None
    ) -> Self:
        """The preset's defaults with `overrides` (checked against their specs)."""
        names = _names(cls)
        foreign = sorted(set(overrides or {}) - set(names))
        if foreign:
            raise ParamError(
                f"{cls.__name__} holds no parameter {', '.join(map(repr, foreign))}"
                f"{did_you_mean(foreign[0], names)}; it holds: {', '.join(names)}"
            )
        return cls.from_values(cls.TABLE.resolve(preset, overrides))

    @classmethod
    def from_values(cls, values: Mapping[str, object]) -> Self:
        """The object's fields picked from `values` (a node's or a run's resolved values)."""
        kwargs: dict[str, object] = {}
        for name, block, spec_ in _layout(cls):
            if block is not None:
                kwargs[name] = block.from_values(values)
            elif spec_ is not None:
                try:
                    raw = values[name]
                except KeyError:
                    raise ParamError(
                        f"{cls.__name__} needs {name!r}: missing from the values given"
                    ) from None
                kind = spec_.kind
                # Already of its kind (a resolved value): taken as it is, once finite.
                if (
                    type(raw) is kind
                    and not spec_.choices
                    and (not isinstance(raw, float) or math.isfinite(raw))
                ):
                    kwargs[name] = raw
                else:
                    kwargs[name] = spec_.coerce(raw)
        make: Callable[..., Self] = cls
        return make(**kwargs)

    def values(self) -> dict[str, Value]:
        """Every parameter the object holds, nested blocks flattened: ``name -> value``."""
        out: dict[str, Value] = {}
        for name, block, _ in _layout(type(self)):
            value = getattr(self, name)
            if block is not None:
                out.update(value.values())
            else:
                out[name] = value
        return out

    def with_values(self, **changes: object) -> Self:
        """A copy with `changes` (parameter names), each checked against its spec."""
        names = _names(type(self))
        for name in changes:
            if name not in names:
                raise ParamError(
                    f"{type(self).__name__} holds no parameter {name!r}{did_you_mean(name, names)}"
                )
        checked = {n: self.TABLE[n].check(v) for n, v in changes.items()}
        return type(self).from_values({**self.values(), **checked})


_Row = tuple[str, "type[Settings] | None", "ParamSpec | None"]
_LAYOUTS: dict[type, tuple[_Row, ...]] = {}


def _layout(cls: type[Settings]) -> tuple[_Row, ...]:
    """(field, nested Settings class, spec) of `cls`: a nested block or a parameter, checked
    once against its TABLE (a plain field must name a parameter of the table and carry its
    spec's type)."""
    layout = _LAYOUTS.get(cls)
    if layout is not None:
        return layout
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls.__name__} must be a @dataclass(frozen=True, slots=True)")
    hints = typing.get_type_hints(cls)
    rows: list[_Row] = []
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        if isinstance(hint, type) and issubclass(hint, Settings):
            rows.append((f.name, hint, None))
            continue
        if f.name not in cls.TABLE:
            raise TypeError(f"{cls.__name__}.{f.name} is no parameter of its TABLE")
        if hint is not cls.TABLE[f.name].kind:
            raise TypeError(
                f"{cls.__name__}.{f.name} is typed {hint!r}, its spec holds "
                f"{cls.TABLE[f.name].kind.__name__}"
            )
        rows.append((f.name, None, cls.TABLE[f.name]))
    layout = _LAYOUTS[cls] = tuple(rows)
    return layout


def _names(cls: type[Settings]) -> list[str]:
    """The parameter names `cls` holds, nested blocks included."""
    out: list[str] = []
    for name, block, _ in _layout(cls):
        out.extend(_names(block) if block is not None else [name])
    return out


# Physical plant (model page, Section 1). Assumed values are marked there.
PLANT_PARAMS = ParamTable(
    (
        spec("control_period", "s", 0.0005, 1e-4, 1e-2, "control and sensor period T_s (2 kHz)"),
        spec("mass", "kg", {"paper-sim": 0.071, "rig": 0.078}, 1e-3, 10.0, "suspended mass m"),
        spec("rod_length", "m", 0.096, 1e-3, 1.0, "magnet rod length l1"),
        spec("rod_radius", "m", 0.005, 1e-4, 0.1, "magnet rod radius a1"),
        spec("remanence", "T", 0.6, 0.01, 2.0, "rod remanence B1"),
        spec("turns", "", {"paper-sim": 250, "rig": 252}, 1, 10000, "turns per coil N"),
        spec(
            "coil_radius",
            "m",
            {"paper-sim": 0.2, "rig": 0.065},
            1e-3,
            2.0,
            "equivalent coil radius a2",
        ),
        spec(
            "coil_distance",
            "m",
            {"paper-sim": 0.24, "rig": 0.312},
            0.01,
            5.0,
            "distance d from coil 0 to coil 9",
        ),
        spec(
            "coil_mode",
            "",
            "anti-series",
            None,
            None,
            "anti-series: both coils, one current (Fig. 3); single: coil 0 only (Eq. 12)",
            ("anti-series", "single"),
        ),
        spec(
            "inductance", "H", {"paper-sim": 0.048, "rig": 0.010}, 1e-5, 10.0, "coil inductance L"
        ),
        spec("resistance", "ohm", 0.5, 1e-3, 100.0, "coil resistance R"),
        # At most the chopper's 110 VDC supply (paper Section 6, model page Section 1): the
        # amplifier cannot apply more, and a controller that believes it can winds up.
        spec(
            "u_max",
            "V",
            110.0,
            1.0,
            110.0,
            "chopper supply limit |u| <= u_max (at most the rig's 110 VDC chopper)",
        ),
        spec("i_max", "A", 50.0, 0.1, 500.0, "coil current limit |I| <= i_max"),
        spec("x0", "m", {"paper-sim": 0.125, "rig": 0.161}, 0.0, 5.0, "initial rod position"),
        spec("substeps", "", 2, 1, 64, "RK4 substeps per control period"),
    )
)

# CCD line sensor and coil current sensor (model page, Section 2).
SENSOR_PARAMS = ParamTable(
    (
        spec("ccd_noise", "m", 2e-6, 0.0, 1e-3, "CCD position noise, rms"),
        spec(
            "ccd_resolution",
            "m",
            2.5e-6,
            0.0,
            1e-3,
            "CCD quantisation step: 2048 px over 50 mm with 1/10-px edge interpolation; 0 = off",
        ),
        spec("ccd_latency", "samples", 0, 0, 100, "CCD latency in whole samples"),
        spec("ccd_dropout", "", 0.0, 0.0, 1.0, "probability that a CCD sample is missed"),
        spec("current_noise", "A", 0.01, 0.0, 10.0, "current sensor noise, rms"),
        spec("sensor_seed", "", 1, 0, 2**31 - 1, "seed of the sensor noise generators"),
    )
)

# External (aerodynamic) disturbance f_d, positive along -x as in m x'' = F_em - f_d.
DISTURBANCE_PARAMS = ParamTable(
    (
        spec(
            "disturbance",
            "",
            "none",
            None,
            None,
            "disturbance profile",
            ("none", "step", "square", "random", "aero", "sine"),
        ),
        spec(
            "disturbance_amplitude",
            "N",
            0.3,
            -20.0,
            20.0,
            "step/square height, random bound (+-), aero mean drag, sine amplitude",
        ),
        spec("disturbance_start", "s", 1.0, 0.0, 1e6, "time the disturbance switches on"),
        spec("disturbance_period", "s", 2.0, 1e-3, 1e3, "square-wave or sine period"),
        spec("disturbance_duty", "", 0.5, 0.0, 1.0, "square-wave duty cycle"),
        spec("disturbance_hold", "s", 0.005, 5e-4, 100.0, "random profile hold time per value"),
        spec("disturbance_seed", "", 7, 0, 2**31 - 1, "seed of the random and aero profiles"),
        spec("aero_ramp", "s", 0.5, 0.0, 100.0, "aero: wind-on ramp time to the mean drag"),
        spec("aero_buffet", "N", 0.05, 0.0, 20.0, "aero: buffeting force, rms"),
        spec("aero_buffet_hz", "Hz", 20.0, 0.1, 500.0, "aero: buffeting corner frequency"),
    )
)

# The plant model the estimator and controller carry (force law and mass): the same specs,
# so a node's model of the plant is declared exactly like the plant's own parameters.
MODEL_PARAMS = PLANT_PARAMS.subset(
    (
        "mass",
        "rod_length",
        "rod_radius",
        "remanence",
        "turns",
        "coil_radius",
        "coil_distance",
        "coil_mode",
    )
)

# Of the loop's inputs, read by the estimator and the controller alike (one definition).
# Degrade, do not chop: under load a real-time input is often a few periods late (2 was
# the default once, and 31-58 % of a fault-free loaded run's commands were the safe 0 V);
# within this bound a late input is bridged (counted degraded), past it the loop gives
# the safe output. 40 periods (20 ms at 2 kHz) is inside the plant side's command_hold
# (25 ms, msbs.runtime.coil_guard), so a lost position stream reaches the coil as the
# controller's safe output, and a lost controller as the plant's watchdog.
LOOP_PARAMS = ParamTable(
    (
        spec(
            "stale_timeout",
            "periods",
            40.0,
            1.0,
            400.0,
            "an input more than one period late is bridged (degraded, counted) until it is "
            "this many control periods behind the position sample; then it is stale: the "
            "controller gives the safe output (current, position stream) or no compensation "
            "(estimate), the estimator marks its estimate invalid (current)",
        ),
        spec(
            "allow_unstable",
            "",
            False,
            None,
            None,
            "start even when the whole-loop check finds the loop unstable, with a warning "
            "(a deliberate demonstration, such as the paper's Fig. 8 at k_m = 105 V/N, in "
            "simulation; never on a rig); run-time changes are still checked",
        ),
    )
)


# The plant's (or the hardware bridge's) start gate: who besides the loop step 0 waits for
# (msbs.topics.missing_links).
GATE_PARAMS = ParamTable(
    (
        spec(
            "wait_for",
            "",
            "",
            None,
            None,
            "comma-separated names of recorders and monitors (besides the loop's nodes) whose "
            "readiness reports step 0 waits for: every topic each of them reads must have "
            "matched at both ends; lockstep also keeps their takes within 1000 messages of "
            "the publishers (no loss to a slow recorder)",
        ),
    )
)

# The force-law calibration (msbs calibrate) that the estimator and the balance load at
# start-up (msbs.plant.calibration). Empty: the model's g(x) as it stands.
CALIBRATION_PARAMS = ParamTable(
    (
        spec(
            "calibration_file",
            "",
            "",
            None,
            None,
            "calibration YAML written by msbs calibrate (g(x) fitted to known loads); "
            "empty: the model's force law",
        ),
    )
)
