"""One definition of every tunable: name, unit, default per preset, allowed range.

The core classes read their values from these specs and the ROS nodes declare their
parameters from the same specs, so the two can never disagree. Each package owns the
specs of its own block (plant and sensors here, estimator and controller in theirs);
`msbs_core.params` holds the shared machinery and the preset names.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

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

    @property
    def kind(self) -> type:
        d = self.default
        sample = next(iter(d.values())) if isinstance(d, Mapping) else d
        return type(sample)

    def default_for(self, preset: str) -> Value:
        check_preset(preset)
        if isinstance(self.default, Mapping):
            return self.default[preset]
        return self.default

    def range_text(self) -> str:
        if self.choices:
            return "one of " + ", ".join(self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "any text"
        return f"[{self.lo:g}, {self.hi:g}] {self.unit}".rstrip()

    def check(self, value: object) -> Value:
        """Return `value` coerced to the spec's type, or raise ParamError naming the range."""
        kind = self.kind
        bad = ParamError(f"{self.name}={value!r} is out of range: allowed {self.range_text()}")
        if kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false", "1", "0"):
                return value.lower() in ("true", "1")
            raise bad
        if kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise bad
            return value
        if isinstance(value, bool):
            raise bad
        try:
            num = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            # Say what is wrong with the value itself, not that it is outside the range.
            raise ParamError(f"{self.name}={value!r} is not a number: allowed "
                             f"{self.range_text()}") from None
        if not math.isfinite(num):
            raise bad
        if self.lo is not None and num < self.lo or self.hi is not None and num > self.hi:
            raise bad
        if kind is int:
            if num != int(num):
                raise ParamError(f"{self.name}={value!r} is not a whole number: allowed "
                                 f"{self.range_text()}")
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

    def __iter__(self):  # noqa: ANN204 - iterator of specs
        return iter(self.specs)

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __getitem__(self, name: str) -> ParamSpec:
        try:
            return self._by_name[name]
        except KeyError:
            known = ", ".join(sorted(self._by_name))
            raise ParamError(f"unknown parameter {name!r}{did_you_mean(name, self._by_name)}"
                             f"; known: {known}") from None

    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def defaults(self, preset: str) -> dict[str, Value]:
        return {s.name: s.default_for(preset) for s in self.specs}

    def resolve(self, preset: str, overrides: Mapping[str, object] | None = None
                ) -> dict[str, Value]:
        """Defaults of `preset` with validated overrides applied."""
        values = self.defaults(preset)
        for name, value in (overrides or {}).items():
            values[name] = self[name].check(value)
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
        return ParamTable(tuple(self[n] for n in names))


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """The text ` (did you mean a or b?)` naming the known names close to a mistyped
    `name`, or "" when none is close."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    return f" (did you mean {' or '.join(close)}?)" if close else ""


def check_preset(preset: str) -> str:
    if preset not in PRESETS:
        raise ParamError(f"preset={preset!r} is unknown: allowed one of {', '.join(PRESETS)}")
    return preset


def parse_assignment(text: str) -> tuple[str, str]:
    """Split a command-line `name=value`."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ParamError(f"expected name=value, got {text!r}")
    return name.strip(), value.strip()


def spec(name: str, unit: str, default: Value | Mapping[str, Value], lo: float | None,
          hi: float | None, description: str, choices: tuple[str, ...] = ()) -> ParamSpec:
    return ParamSpec(name, unit, description, default, lo, hi, choices)


# Physical plant (model page, Section 1). Assumed values are marked there.
PLANT_PARAMS = ParamTable((
    spec("control_period", "s", 0.0005, 1e-4, 1e-2, "control and sensor period T_s (2 kHz)"),
    spec("mass", "kg", {"paper-sim": 0.071, "rig": 0.078}, 1e-3, 10.0, "suspended mass m"),
    spec("rod_length", "m", 0.096, 1e-3, 1.0, "magnet rod length l1"),
    spec("rod_radius", "m", 0.005, 1e-4, 0.1, "magnet rod radius a1"),
    spec("remanence", "T", 0.6, 0.01, 2.0, "rod remanence B1"),
    spec("turns", "", {"paper-sim": 250, "rig": 252}, 1, 10000, "turns per coil N"),
    spec("coil_radius", "m", {"paper-sim": 0.2, "rig": 0.065}, 1e-3, 2.0,
          "equivalent coil radius a2"),
    spec("coil_distance", "m", {"paper-sim": 0.24, "rig": 0.312}, 0.01, 5.0,
          "distance d from coil 0 to coil 9"),
    spec("coil_mode", "", "anti-series", None, None,
          "anti-series: both coils, one current (Fig. 3); single: coil 0 only (Eq. 12)",
          ("anti-series", "single")),
    spec("inductance", "H", {"paper-sim": 0.048, "rig": 0.010}, 1e-5, 10.0, "coil inductance L"),
    spec("resistance", "ohm", 0.5, 1e-3, 100.0, "coil resistance R"),
    # At most the chopper's 110 VDC supply (paper Section 6, model page Section 1): the
    # amplifier cannot apply more, and a controller that believes it can winds up.
    spec("u_max", "V", 110.0, 1.0, 110.0,
         "chopper supply limit |u| <= u_max (at most the rig's 110 VDC chopper)"),
    spec("i_max", "A", 50.0, 0.1, 500.0, "coil current limit |I| <= i_max"),
    spec("x0", "m", {"paper-sim": 0.125, "rig": 0.161}, 0.0, 5.0, "initial rod position"),
    spec("substeps", "", 2, 1, 64, "RK4 substeps per control period"),
))

# CCD line sensor and coil current sensor (model page, Section 2).
SENSOR_PARAMS = ParamTable((
    spec("ccd_noise", "m", 2e-6, 0.0, 1e-3, "CCD position noise, rms"),
    spec("ccd_resolution", "m", 2.5e-6, 0.0, 1e-3,
          "CCD quantisation step: 2048 px over 50 mm with 1/10-px edge interpolation; 0 = off"),
    spec("ccd_latency", "samples", 0, 0, 100, "CCD latency in whole samples"),
    spec("ccd_dropout", "", 0.0, 0.0, 1.0, "probability that a CCD sample is missed"),
    spec("current_noise", "A", 0.01, 0.0, 10.0, "current sensor noise, rms"),
    spec("sensor_seed", "", 1, 0, 2**31 - 1, "seed of the sensor noise generators"),
))

# External (aerodynamic) disturbance f_d, positive along -x as in m x'' = F_em - f_d.
DISTURBANCE_PARAMS = ParamTable((
    spec("disturbance", "", "none", None, None, "disturbance profile",
          ("none", "step", "square", "random", "aero", "sine")),
    spec("disturbance_amplitude", "N", 0.3, -20.0, 20.0,
          "step/square height, random bound (+-), aero mean drag, sine amplitude"),
    spec("disturbance_start", "s", 1.0, 0.0, 1e6, "time the disturbance switches on"),
    spec("disturbance_period", "s", 2.0, 1e-3, 1e3, "square-wave or sine period"),
    spec("disturbance_duty", "", 0.5, 0.0, 1.0, "square-wave duty cycle"),
    spec("disturbance_hold", "s", 0.005, 5e-4, 100.0, "random profile hold time per value"),
    spec("disturbance_seed", "", 7, 0, 2**31 - 1, "seed of the random and aero profiles"),
    spec("aero_ramp", "s", 0.5, 0.0, 100.0, "aero: wind-on ramp time to the mean drag"),
    spec("aero_buffet", "N", 0.05, 0.0, 20.0, "aero: buffeting force, rms"),
    spec("aero_buffet_hz", "Hz", 20.0, 0.1, 500.0, "aero: buffeting corner frequency"),
))

# The plant model the estimator and controller carry (force law and mass): the same specs,
# so a node's model of the plant is declared exactly like the plant's own parameters.
MODEL_PARAMS = PLANT_PARAMS.subset(("mass", "rod_length", "rod_radius", "remanence", "turns",
                                    "coil_radius", "coil_distance", "coil_mode"))

# Of the loop's inputs, read by the estimator and the controller alike (one definition).
# A few periods only: the rig's own command watchdog zeroes the coil after 2 periods
# (docs/rig-protocol.md), and every period of a stale input is a period the loop runs
# open on old data; 10 periods is 5 ms at 2 kHz.
LOOP_PARAMS = ParamTable((
    spec("stale_timeout", "periods", 2.0, 1.0, 10.0,
         "an input this many control periods behind the position sample is stale: the "
         "controller gives the safe output (current, position stream) or no compensation "
         "(estimate), the estimator marks its estimate invalid (current)"),
    spec("allow_unstable", "", False, None, None,
         "start even when the whole-loop check finds the loop unstable, with a warning "
         "(a deliberate demonstration, such as the paper's Fig. 8 at k_m = 105 V/N, in "
         "simulation; never on a rig); run-time changes are still checked"),
))


# The plant's (or the hardware bridge's) start gate: who besides the loop step 0 waits for
# (msbs_core.topics.missing_links).
GATE_PARAMS = ParamTable((
    spec("wait_for", "", "", None, None,
         "comma-separated names of recorders and monitors (besides the loop's nodes) whose "
         "readiness reports step 0 waits for: every topic each of them reads must have "
         "matched at both ends; lockstep also keeps their takes within 1000 messages of "
         "the publishers (no loss to a slow recorder)"),
))

# The force-law calibration (msbs calibrate) that the estimator and the balance load at
# start-up (msbs_core.calibration). Empty: the model's g(x) as it stands.
CALIBRATION_PARAMS = ParamTable((
    spec("calibration_file", "", "", None, None,
         "calibration YAML written by msbs calibrate (g(x) fitted to known loads); "
         "empty: the model's force law"),
))
