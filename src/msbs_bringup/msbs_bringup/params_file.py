"""One parameter file for a run (issue 25, item 4): `msbs run --params-file FILE` and
`msbs sim --params-file FILE` read a ROS 2 parameter file, the format `ros2 run ...
--ros-args --params-file` and `ros2 launch` read, and check all of it against the nodes'
ParamSpec tables before anything starts (docs/params-file.md).

    /**:                      # every node of the graph that declares the name
      ros__parameters:
        preset: rig
        k_p: 600.0
    /controller:              # (or `controller:`) that node only; wins over /**
      ros__parameters:
        k_m: 22.0

Sections are `/**` and the graph's node names (msbs_bringup.node_registry: plant,
ccd_sensor, disturbance_estimator, controller, balance; on a rig `plant` is the hardware
bridge and there is no ccd_sensor; with `msbs run --dof 6` the 6-DOF graph's,
node_registry.sixdof_nodes: plant, pose_sensor, disturbance_estimator, controller, on a
rig the 6-DOF bridge as plant and no pose_sensor). Each
graph is a `Graph` (`one_axis_graph`, `sixdof_graph`): its nodes' tables, its model's table,
its scenarios and controllers; `apply` reads a file for a run of it by the rules below. A
node's own section wins over `/**` wherever it stands in the file, as rclpy and rclcpp apply
them. A file is refused, with one line naming the file, the section or node and the
parameter, for: a name no node of the section declares (with the close names, as `--set`
says them), a value of the wrong type (a quoted number, a whole number for a float is fine,
a float for a whole number is not, as rcl types them), a value out of its spec's range, a
section that names no node of the graph, a second section of one node, other wildcards or
namespaces, two presets, a duplicated key and malformed YAML.

Precedence, lowest first: the preset's defaults; --scenario and --controller; the file;
--seed; --set. An option given on the command line wins over the file: an explicit
--scenario or --controller sets its parameters over the file's, an explicit --preset must
agree with the file's `preset`. Without them the file's values stand and the run's
scenario and controller are named after them (the one-axis scenario its `disturbance`,
the 6-DOF one whose every value is in force; `estimator` with `compensation`). `lockstep`,
`executor`, `duration`, `wait_for` and, with --rig, `rig_address` and `rig_port` are set
by msbs run's own options: the file may repeat them (as --write-params writes them) but
not contradict them (`duration` and `wait_for`, the plant's for ros2 launch, at their
defaults only).
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from msbs.params import PRESETS, ParamError, ParamSpec, ParamTable, Value, did_you_mean

__all__ = [
    "CASE_OPTIONS",
    "RUNNER_OWNED",
    "SECTION",
    "WILDCARD",
    "Graph",
    "ParamsFile",
    "Unset",
    "apply",
    "apply_to_run",
    "apply_to_sim",
    "check_value",
    "explicit",
    "launch_parameters",
    "load",
    "name_case",
    "one_axis_graph",
    "settle",
    "sixdof_graph",
    "split",
    "unset_defaults",
    "write",
]

SECTION = "ros__parameters"
WILDCARD = "/**"
# Node parameters that msbs run sets from its own options (the option that sets each).
RUNNER_OWNED = {
    "lockstep": "--lockstep",
    "executor": "--executor",
    "duration": "--duration",
    "wait_for": "msbs run itself",
    "rig_address": "--rig",
    "rig_port": "--rig",
}


class Unset(str):
    """A command-line option's default, told apart from the same value given explicitly
    (`--preset paper-sim`): what the file may set, unlike what the user typed. `settle`
    turns it back into a plain str before the run uses it."""

    __slots__ = ()


CASE_OPTIONS = ("preset", "scenario", "controller")


def unset_defaults(parser: argparse.ArgumentParser) -> None:
    """Make the defaults of --preset, --scenario and --controller Unset, so `settle` can
    tell them from the same values given; the help shows the same text."""
    parser.set_defaults(**{n: Unset(parser.get_default(n)) for n in CASE_OPTIONS})


def settle(args: argparse.Namespace) -> None:
    """Record in `args.explicit` which of --preset, --scenario and --controller the
    command line gave, and make their values plain str again."""
    args.explicit = frozenset(
        n for n in CASE_OPTIONS if not isinstance(getattr(args, n, None), Unset)
    )
    for n in CASE_OPTIONS:
        if hasattr(args, n):
            setattr(args, n, str(getattr(args, n)))


def explicit(args: argparse.Namespace, option: str) -> bool:
    """Whether --`option` was given on the command line (`settle`; True if unknown)."""
    return option in getattr(args, "explicit", CASE_OPTIONS)


@dataclass(frozen=True)
class ParamsFile:
    """A checked parameter file: its path, its `preset` (None: not set) and, per node of
    the graph, the values it gives that node (`/**` merged under the node's own section),
    each converted by the node's spec."""

    path: str
    preset: str | None
    nodes: dict[str, dict[str, Value]] = field(default_factory=dict)

    def names(self) -> set[str]:
        """Every parameter name the file sets on some node."""
        return {n for values in self.nodes.values() for n in values}


class _DuplicateKey(yaml.constructor.ConstructorError):
    """A key given twice in one mapping of a parameter file."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses a key given twice in one mapping (PyYAML keeps
    the last silently: a duplicated `k_p` would run with whichever came last)."""


def _mapping(loader: _Loader, node: yaml.MappingNode) -> dict[Any, Any]:
    seen: set[object] = set()
    for key_node, _value in node.value:
        key = loader.construct_object(key_node)
        if isinstance(key, str) and key in seen:
            mark = key_node.start_mark
            raise _DuplicateKey(None, None, f"{key!r} is given twice (line {mark.line + 1})")
        seen.add(key)
    return loader.construct_mapping(node)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)

_KIND_TEXT = {float: "a number", int: "a whole number", bool: "true or false", str: "text"}


def _yaml_text(value: object) -> str:
    """`value` as the file writes it (true, 0.5, 'text')."""
    return str(value).lower() if isinstance(value, bool) else repr(value)


def _what(value: object) -> str:
    if value is None:
        return "no value"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a flag)"
    if isinstance(value, str):
        return f"the text {value!r}"
    if isinstance(value, int | float):
        return f"the number {value!r}"
    if isinstance(value, list):
        return "a list"
    return "a mapping"


def check_value(s: ParamSpec, value: object, where: str) -> Value:
    """`value` from a parameter file checked by `s` as rcl types it (a YAML string is
    never a number or a flag, a float never a whole number; a whole number is a float's
    value), then by its range; ParamError prefixed with `where` (file and node)."""
    kind = s.kind
    if isinstance(value, bool):
        ok = kind is bool
    elif isinstance(value, int):
        ok = kind in (int, float)
    elif isinstance(value, float):
        ok = kind is float
    else:
        ok = isinstance(value, str) and kind is str
    if not ok:
        raise ParamError(
            f"{where}: {s.name}: wrong type: {_what(value)}, expected {_KIND_TEXT[kind]} "
            f"(allowed {s.range_text()})"
        )
    try:
        return s.check(value)
    except ParamError as exc:
        raise ParamError(f"{where}: {exc}") from None


def _read(path: str) -> object:
    p = Path(path)
    if not p.is_file():
        raise ParamError(
            f"--params-file {path}: "
            + ("is a directory; give a file" if p.is_dir() else "no such file")
        )
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ParamError(f"--params-file {path}: cannot be read: {exc}") from None
    try:
        return yaml.load(text, Loader=_Loader)  # a SafeLoader: builds plain data only
    except _DuplicateKey as exc:
        raise ParamError(f"--params-file {path}: {exc.problem}: keep one") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ParamError(
            f"--params-file {path}: not valid YAML{at}: {' '.join(str(problem).split())}"
        ) from None


def _section_nodes(
    path: str, key: object, tables: Mapping[str, ParamTable], executables: Mapping[str, str]
) -> tuple[str, ...]:
    """The graph's nodes a section's key names (all of them for /**), or ParamError."""
    nodes = ", ".join(tables)
    if not isinstance(key, str):
        raise ParamError(f"{path}: section {key!r} is not a node name (the graph's: {nodes})")
    if key in (WILDCARD, "**"):
        return tuple(tables)
    name = key[1:] if key.startswith("/") else key
    if name in tables:
        return (name,)
    if "*" in key:
        raise ParamError(
            f"{path}: section {key!r}: msbs reads the wildcard {WILDCARD} and node names "
            f"only (the graph's: {nodes})"
        )
    if "/" in name:
        raise ParamError(
            f"{path}: section {key!r}: the msbs nodes are in the root namespace (the "
            f"graph's: {nodes})"
        )
    hint = (
        f" ({name} is the executable of node {executables[name]})"
        if name in executables
        else did_you_mean(name, tables)
    )
    raise ParamError(
        f"{path}: section {key!r} names no node of the graph{hint}; its nodes: {nodes}"
    )


def load(
    path: str,
    tables: Mapping[str, ParamTable],
    executables: Mapping[str, str] | None = None,
    elsewhere: Mapping[str, str] | None = None,
) -> ParamsFile:
    """Read and check the parameter file at `path` against `tables` (node name -> the
    table the node declares: msbs_bringup.node_registry.node_tables). `executables`
    (executable -> node name) and `elsewhere` (parameter -> where it is declared
    instead, such as the other graph's nodes) only make the refusals' hints."""
    doc = _read(path)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ParamError(
            f"--params-file {path}: expected sections `{WILDCARD}:` or `<node>:` with "
            f"`{SECTION}:`, got {_what(doc)}"
        )
    wild: dict[str, dict[str, Value]] = {n: {} for n in tables}
    own: dict[str, dict[str, Value]] = {n: {} for n in tables}
    owners: dict[str, str] = {}
    presets: dict[str, str] = {}
    for key, body in doc.items():
        nodes = _section_nodes(path, key, tables, executables or {})
        where = f"{path}: {key}" if len(nodes) > 1 else f"{path}: node {nodes[0]}"
        if len(nodes) == 1:
            if nodes[0] in owners:
                raise ParamError(
                    f"{path}: node {nodes[0]} has two sections, {owners[nodes[0]]!r} and "
                    f"{key!r}: merge them"
                )
            owners[nodes[0]] = str(key)
        for name, value in _section_params(where, key, body).items():
            name = str(name)
            if name == "preset":
                if value not in PRESETS:
                    raise ParamError(
                        f"{where}: preset: {_what(value)} is unknown: allowed one of "
                        f"{', '.join(PRESETS)}"
                    )
                presets[str(key)] = str(value)
                continue
            takers = [n for n in nodes if name in tables[n]]
            if not takers:
                raise _unknown_parameter(where, name, value, nodes, tables, elsewhere)
            for n in takers:
                checked = check_value(tables[n][name], value, where)
                (wild if len(nodes) > 1 else own)[n][name] = checked
    if len(set(presets.values())) > 1:
        said = ", ".join(f"{k} {v}" for k, v in presets.items())
        raise ParamError(f"{path}: the sections name different presets ({said}): give one")
    preset = next(iter(presets.values()), None)
    return ParamsFile(path, preset, {n: {**wild[n], **own[n]} for n in tables})


def _section_params(where: str, key: object, body: object) -> dict[object, object]:
    """The `name: value` lines of one section (`<key>: {SECTION}: {...}`), refused with
    ParamError naming the section when it is shaped otherwise."""
    if not isinstance(body, dict) or set(body) != {SECTION}:
        raise ParamError(
            f"{where}: expected `{SECTION}:` and nothing else under {key!r}"
            + (f", got {', '.join(map(str, body))}" if isinstance(body, dict) else "")
        )
    params = body[SECTION] or {}
    if not isinstance(params, dict):
        raise ParamError(f"{where}: {SECTION} must hold name: value lines, got {_what(params)}")
    return params


def _unknown_parameter(
    where: str,
    name: str,
    value: object,
    nodes: tuple[str, ...],
    tables: Mapping[str, ParamTable],
    elsewhere: Mapping[str, str] | None,
) -> ParamError:
    """The refusal of a parameter no node of its section takes, with the best hint: a
    close name, the node that does take it, where it is declared instead."""
    known = sorted({"preset", *(p for n in nodes for p in tables[n].names())})
    hint = did_you_mean(name, known)
    others = [n for n in tables if name in tables[n]]
    if not hint and others:
        hint = f" (node {' and '.join(others)} takes it: put it there or under /**)"
    if not hint and elsewhere and name in elsewhere:
        hint = f" ({elsewhere[name]})"
    if isinstance(value, dict):
        hint += " (nested parameters are none of msbs's)"
    return ParamError(f"{where}: unknown parameter {name!r}{hint}")


def split(
    pf: ParamsFile, tables: Mapping[str, ParamTable]
) -> tuple[dict[str, Value], dict[str, dict[str, Value]]]:
    """(the values the file gives every node that declares them alike, which act as
    --set does; per node, the rest: values for that node alone)."""
    common: dict[str, Value] = {}
    rest: dict[str, dict[str, Value]] = {n: {} for n in pf.nodes}
    for name in sorted(pf.names()):
        takers = [n for n, t in tables.items() if name in t]
        given = [pf.nodes[n][name] for n in takers if name in pf.nodes.get(n, {})]
        if len(given) == len(takers) and all(v == given[0] for v in given):
            common[name] = given[0]
        else:
            for n in takers:
                if name in pf.nodes.get(n, {}):
                    rest[n][name] = pf.nodes[n][name]
    return common, {n: v for n, v in rest.items() if v}


def _preset(args: argparse.Namespace, pf: ParamsFile) -> None:
    if pf.preset is None:
        return
    if explicit(args, "preset") and args.preset != pf.preset:
        raise ParamError(
            f"{pf.path}: preset {pf.preset}, but --preset {args.preset}: give one of them"
        )
    args.preset = pf.preset


@dataclass(frozen=True)
class Graph:
    """What a parameter file of one graph is checked and applied against: its nodes'
    tables (node name -> table), the model's table (its names go to the model, the rest
    to the nodes alone), what --scenario and --controller set (name -> values) and, for
    the refusals' hints, executables (executable -> node name) and `elsewhere`
    (parameter -> where it is declared instead). `scenario_keys`: the values that name
    a scenario after a file (`name_case`; None: all of the scenario's)."""

    tables: Mapping[str, ParamTable]
    model: ParamTable
    scenarios: Mapping[str, Mapping[str, object]]
    controllers: Mapping[str, Mapping[str, object]]
    executables: Mapping[str, str] = field(default_factory=dict)
    elsewhere: Mapping[str, str] = field(default_factory=dict)
    scenario_keys: tuple[str, ...] | None = None


def one_axis_graph(rig: bool = False) -> Graph:
    """The one-axis graph's (the rig's with `rig`: the hardware bridge for plant_sim and
    ccd_sensor), msbs_bringup.node_registry.graph_nodes."""
    from msbs.loop.simulator import ALL_PARAMS, SIM_CONTROLLERS
    from msbs.plant.disturbance import SCENARIOS
    from msbs_bringup.node_registry import BRIDGE, graph_nodes, node_tables

    tables = node_tables(rig)
    executables = {row[1]: row[2] for row in graph_nodes(rig)}
    other = node_tables(not rig)
    elsewhere = {
        p: ("a hardware_bridge parameter: give --rig" if not rig else "not the bridge's")
        for t in other.values()
        for p in t.names()
        if not any(p in t2 for t2 in tables.values())
    }
    if not rig:
        executables[BRIDGE[1]] = BRIDGE[2]
    return Graph(
        tables, ALL_PARAMS, SCENARIOS, SIM_CONTROLLERS, executables, elsewhere, ("disturbance",)
    )


def sixdof_graph(rig: bool = False) -> Graph:
    """The 6-DOF graph's (msbs_bringup.node_registry.sixdof_nodes: `msbs run --dof 6`; the
    rig's with `rig`: the 6-DOF bridge, node plant, for the plant and the pose sensor, so
    a pose_sensor section is refused as the one-axis rig run refuses ccd_sensor's); a name
    only the one-axis nodes, or only the other of the simulated and the rig graph,
    declares is refused saying so."""
    from msbs.sixdof.simulator import (
        SIXDOF_CONTROLLERS,
        SIXDOF_OFFLINE_SCENARIOS,
        SIXDOF_PARAMS_ALL,
        SIXDOF_SCENARIOS,
    )
    from msbs_bringup.node_registry import node_classes, node_tables, sixdof_nodes

    def tables_of(rig: bool) -> dict[str, ParamTable]:
        return {n: c.TABLE for n, c in node_classes(rows=sixdof_nodes(rig)).items()}

    tables = tables_of(rig)
    other = "not the 6-DOF bridge's" if rig else "a sixdof_hardware_bridge parameter: give --rig"
    elsewhere = {
        p: hint
        for hint, others in (
            ("a one-axis node's parameter, none of the 6-DOF graph's: drop --dof 6", node_tables()),
            (other, tables_of(not rig)),
        )
        for t in others.values()
        for p in t.names()
        if not any(p in t2 for t2 in tables.values())
    }
    return Graph(
        tables,
        SIXDOF_PARAMS_ALL,
        {**SIXDOF_SCENARIOS, **SIXDOF_OFFLINE_SCENARIOS},
        SIXDOF_CONTROLLERS,
        {row[1]: row[2] for row in sixdof_nodes(rig)},
        elsewhere,
    )


def _case_names(args: argparse.Namespace, graph: Graph) -> set[str]:
    """The parameters an explicit --scenario or --controller sets (they win over the
    file's)."""
    names: set[str] = set()
    if explicit(args, "scenario"):
        names |= set(graph.scenarios[args.scenario])
    if explicit(args, "controller"):
        names |= set(graph.controllers[args.controller])
    return names


def _check_runner_owned(
    args: argparse.Namespace,
    pf: ParamsFile,
    tables: Mapping[str, ParamTable],
    extra: dict[str, object],
    node_owned: Mapping[str, Mapping[str, object]] | None = None,
) -> None:
    """Refuse a value of RUNNER_OWNED that contradicts msbs run's own option (`extra`, or
    `node_owned`'s value for that node: the real-time 6-DOF plant's `lockstep` false);
    the plant's duration and wait_for may stand at their defaults only."""
    for name, option in RUNNER_OWNED.items():
        for node, values in pf.nodes.items():
            if name not in values:
                continue
            s = tables[node][name]
            # The plant's duration and wait_for as a file for ros2 launch has them (and
            # --write-params writes them): their defaults, which msbs run replaces.
            at_default = name in ("duration", "wait_for")
            owned = (node_owned or {}).get(node, {})
            ran = owned[name] if name in owned else extra.get(name)
            have = s.default_for(args.preset) if at_default else s.check(ran)
            if values[name] != have:
                raise ParamError(
                    f"{pf.path}: node {node}: {name}: {_yaml_text(values[name])}, but msbs "
                    f"run sets it from {option}"
                    + ("" if at_default else f" ({_yaml_text(have)})")
                    + ": remove it from the file"
                    + (" or give the option" if not at_default else "")
                )


def apply(
    args: argparse.Namespace,
    model: dict[str, object],
    extra: dict[str, object],
    graph: Graph,
    node_owned: Mapping[str, Mapping[str, object]] | None = None,
) -> tuple[dict[str, dict[str, Value]], dict[str, Value]]:
    """Load `args.params_file` for `graph`, set the preset from it, add its common values
    to `model` (the model's parameters) and `extra` (node-only ones) where the command
    line left them (`--set`, `--seed`, the runner's own options already there), and
    return (per node, the values for that node alone; every name the file gives the run,
    with one of its values). `node_owned`: the runner's own values of one node that
    differ from `extra`'s (node -> name -> value), which the file may repeat only.
    ParamError for anything refused (module doc)."""
    tables = graph.tables
    pf = load(args.params_file, tables, graph.executables, graph.elsewhere)
    _preset(args, pf)
    _check_runner_owned(args, pf, tables, extra, node_owned)
    common, per_node = split(pf, tables)
    skip = set(RUNNER_OWNED) | _case_names(args, graph) | set(model) | set(extra)
    given: dict[str, Value] = {}
    for name, value in common.items():
        if name not in skip:
            (model if name in graph.model else extra)[name] = given[name] = value
    alone: dict[str, dict[str, Value]] = {}
    for node, values in per_node.items():
        for name, value in values.items():
            if name not in skip:
                alone.setdefault(node, {})[name] = value
                given.setdefault(name, value)
    return alone, given


def apply_to_run(
    args: argparse.Namespace, model: dict[str, object], extra: dict[str, object], rig: bool
) -> tuple[dict[str, dict[str, Value]], dict[str, Value]]:
    """`apply` for msbs run's one-axis graph (the rig's with `rig`)."""
    return apply(args, model, extra, one_axis_graph(rig))


def apply_to_sim(args: argparse.Namespace) -> dict[str, Value]:
    """The model values of `args.params_file` for msbs sim (one model: a value that
    differs between nodes is refused, naming them), with the preset set from it. The
    node-only parameters (graph, scheduling, guard, balance) mean nothing offline: those
    the file sets away from their defaults are named on stderr, the rest pass quietly."""
    import sys

    from msbs.loop.simulator import ALL_PARAMS
    from msbs_bringup.node_registry import node_tables

    tables = node_tables(False)
    pf = load(args.params_file, tables)
    _preset(args, pf)
    common, per_node = split(pf, tables)
    for node, values in per_node.items():
        for name, value in values.items():
            if name in ALL_PARAMS:
                others = {
                    n: v.get(name, common.get(name, ALL_PARAMS[name].default_for(args.preset)))
                    for n, v in pf.nodes.items()
                    if name in tables[n]
                }
                said = ", ".join(f"{n} {v!r}" for n, v in others.items())
                raise ParamError(
                    f"{pf.path}: node {node}: {name}={value!r} differs between the nodes "
                    f"({said}); msbs sim runs one model: use msbs run"
                )
    unused = sorted(
        n
        for n, v in common.items()
        if n not in ALL_PARAMS
        and any(n in t and v != t[n].default_for(args.preset) for t in tables.values())
    )
    if unused:
        print(
            f"msbs sim: {pf.path}: not used offline: {', '.join(unused)} (node parameters)",
            file=sys.stderr,
        )
    return {n: v for n, v in common.items() if n in ALL_PARAMS}


def name_case(
    args: argparse.Namespace, values: Mapping[str, object], graph: Graph | None = None
) -> None:
    """Name the run's scenario and controller after the values a params file left in
    force, where --scenario or --controller was not given: the first of `graph`'s
    scenarios whose `scenario_keys` values (the one-axis graph's, by default: its
    `disturbance`; all of them without keys) are in force, the first controller mode with
    the same `estimator` and `compensation` (else the default's name stays)."""
    graph = graph or one_axis_graph()
    if not explicit(args, "scenario"):
        keys = graph.scenario_keys
        args.scenario = _first(graph.scenarios, values, keys) or args.scenario
    if not explicit(args, "controller"):
        keys = ("estimator", "compensation")
        args.controller = _first(graph.controllers, values, keys) or args.controller


def _first(
    cases: Mapping[str, Mapping[str, object]],
    values: Mapping[str, object],
    keys: tuple[str, ...] | None,
) -> str | None:
    """The first of `cases` whose values of `keys` (all its own without keys) are those
    of `values`; None if none."""
    for name, case in cases.items():
        if all(values.get(k) == case.get(k) for k in (case if keys is None else keys)):
            return name
    return None


def write(
    path: str,
    params: dict[str, dict[str, Value]],
    title: str,
    tables: Mapping[str, ParamTable],
    unset: Mapping[str, str],
) -> None:
    """--write-params: `params` (node -> every parameter) as a parameter file at `path`
    (msbs_bringup.node_params.params_yaml: `unset` names as comments), said in one line;
    ParamError naming the file if it cannot be written."""
    from msbs_bringup.node_params import params_yaml

    try:
        Path(path).write_text(params_yaml(params, title, tables, unset))
    except OSError as exc:
        raise ParamError(f"--write-params {path}: {exc.strerror}") from None
    print(
        f"msbs run: wrote {path}: {title}; "
        + ", ".join(f"{n} ({len(p)} parameters)" for n, p in params.items())
    )


def launch_parameters(
    path: str, rig: bool = False, given: Mapping[str, Value] | None = None
) -> tuple[str | None, dict[str, dict[str, Value]]]:
    """For the launch file: (the file's preset, per node of the graph the values the
    file gives it, then `given` (the launch's own arguments) for every node that declares
    them), after the same checks as msbs run's. Each node gets only what it declares, so
    a `/**` name of one node never reaches another that would refuse it."""
    from msbs_bringup.node_registry import graph_nodes, node_tables

    tables = node_tables(rig)
    pf = load(path, tables, {row[1]: row[2] for row in graph_nodes(rig)})
    out = {}
    for node, values in pf.nodes.items():
        extra = {k: tables[node][k].check(v) for k, v in (given or {}).items() if k in tables[node]}
        out[node] = {**values, **extra}
    return pf.preset, out
