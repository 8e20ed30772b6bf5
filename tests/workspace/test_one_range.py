"""One tunable, one range everywhere: every ParamSpec of every table in src/, by name.

Each module of every package is imported and each ParamTable it holds at module level is
read; two specs of one name must be the same definition (unit, default, range, choices,
kind), so the plant, its model in the estimator and the controller, the bridge, the
emulated rig and the parameter files cannot give one parameter two ranges (issue 23:
the rig link once took u_max up to 1000 V against the plant's 110 V)."""

from __future__ import annotations

import collections
import importlib
import pkgutil
from pathlib import Path
from types import ModuleType

from msbs.params import ParamSpec, ParamTable

SRC = Path(__file__).resolve().parents[2] / "src"

# Names two different tunables share, each with its reason; the list only shrinks (a test
# fails once a name here has one definition).
SHARED_NAME = {
    # The live view's websocket port (msbs_bringup) and the emulated rig's UDP port: two
    # processes' tunables that share a word, not one tunable.
    "port",
    # plant_sim's lockstep wait for a command (msbs_plant.plant_node: [1e-3, 3600] s,
    # 0.5 s, then it reports the step and resends it: nothing is applied) and the emulated
    # rig's ([1e-3, 600] s, the most a HELLO carries, 0.1 s, then it steps the period with
    # 0 V and the watchdog bit, as a real rig must): two behaviours with their own defaults
    # and bounds, kept apart on purpose; they share the word because both wait in lockstep.
    "lockstep_timeout",
}


def modules() -> list[ModuleType]:
    """Every module of every Python package under src/ (each <pkg>/<pkg>/)."""
    out = []
    for init in sorted(SRC.glob("*/*/__init__.py")):
        name = init.parent.name
        if name != init.parent.parent.name:
            continue
        pkg = importlib.import_module(name)
        out.append(pkg)
        for info in pkgutil.walk_packages(pkg.__path__, name + "."):
            out.append(importlib.import_module(info.name))
    return out


def definition(s: ParamSpec) -> tuple[object, ...]:
    """What must agree between two specs of one name (the description may say more)."""
    default = dict(s.default) if not isinstance(s.default, str | int | float) else s.default
    return (type(s).__name__, s.unit, repr(default), s.lo, s.hi, s.choices, s.kind)


def test_every_tunable_has_one_range_everywhere() -> None:
    seen: dict[str, dict[tuple[object, ...], set[str]]] = collections.defaultdict(dict)
    tables = 0
    for mod in modules():
        for attr, value in vars(mod).items():
            if isinstance(value, ParamTable):
                tables += 1
                for s in value:
                    seen[s.name].setdefault(definition(s), set()).add(f"{mod.__name__}.{attr}")
    assert tables > 20 and len(seen) > 150  # the scan found the tables (not an empty pass)
    clashes = {n: d for n, d in seen.items() if len(d) > 1}
    unexplained = {n: d for n, d in clashes.items() if n not in SHARED_NAME}
    assert not unexplained, "\n".join(
        f"{n}: " + "; ".join(f"{sorted(where)[0]} {d[1:5]}" for d, where in defs.items())
        for n, defs in unexplained.items()
    )
    assert set(clashes) == SHARED_NAME, f"no longer two definitions: {SHARED_NAME - set(clashes)}"
