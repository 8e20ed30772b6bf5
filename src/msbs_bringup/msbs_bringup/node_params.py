"""Parameter composition: from `msbs sim`'s settings to each node's parameters, and to the
command line of each process of a layout (as `ros2 run` starts it)."""

from __future__ import annotations

from collections.abc import Iterable

import yaml

from msbs_bringup.node_registry import graph_layout, graph_nodes, member, node_tables
from msbs_bringup.processes import RunError, executable
from msbs_bringup.simulator import ALL_PARAMS
from msbs_core.params import ParamError, Value
from msbs_graph.parameters import ros_value

__all__ = ["commands", "node_parameters", "params_yaml"]


def node_parameters(
    values: dict[str, object],
    extra: dict[str, object] | None = None,
    full: bool = False,
    rig: bool = False,
    keep: Iterable[str] = (),
) -> dict[str, dict[str, Value]]:
    """Per node, the parameters that differ from the node's preset defaults (plus the
    preset, and the names in `keep` even at their default, such as what the user --set:
    a lockstep node takes thread_priority only when given; every parameter if `full`):
    what `--ros-args -p` gets, or `parameter_overrides` in-process.

    `values` is a `simulator.settings()` dict; `extra` holds node-only parameters
    (lockstep, executor, stale_timeout, ...), each validated by the spec of a node that
    declares it. `rig`: the rig's graph (the hardware bridge for plant_sim and ccd_sensor)."""
    tables = node_tables(rig)
    preset = str(values["preset"])
    extra = dict(extra or {})
    for name in extra:
        if not any(name in t for t in tables.values()):
            known = sorted(
                {n for t in tables.values() for n in t.names()} - set(ALL_PARAMS.names())
            )
            raise ParamError(
                f"unknown parameter {name!r}; besides the model's, the nodes "
                f"take: {', '.join(known)}"
            )
    out: dict[str, dict[str, Value]] = {}
    for node, table in tables.items():
        params: dict[str, Value] = {"preset": preset}
        for s in table:
            if s.name in extra:
                v = s.check(extra[s.name])
            elif s.name in values:
                v = s.check(values[s.name])
            elif full:
                v = s.default_for(preset)
            else:
                continue
            if full or v != s.default_for(preset) or s.name in keep:
                params[s.name] = v
        out[node] = params
    return out


def params_yaml(params: dict[str, dict[str, Value]], title: str) -> str:
    """A `--params-file` document with one section per node."""
    doc = {node: {"ros__parameters": p} for node, p in params.items()}
    return (
        f"# {title}\n# Written by msbs run --write-params (tests/graph/test_nodes.py checks the "
        "shipped files\n# in msbs_bringup/config against the core tables).\n"
        + yaml.safe_dump(doc, sort_keys=False, default_flow_style=False)
    )


def commands(
    params: dict[str, dict[str, Value]], compose: str = "none", rig: bool = False
) -> list[tuple[str, list[str]]]:
    """(process, argv) for each process of the `compose` layout: a node alone as
    `ros2 run <pkg> <exe> --ros-args -p ...`, several as `ros2 run msbs_bringup
    loop_container --nodes a,b --ros-args -p ...` with the union of their parameters
    (the nodes agree on every name they share)."""
    rows = {row[2]: row for row in graph_nodes(rig)}
    out = []
    for group in graph_layout(compose, rig):
        if len(group) == 1:
            argv = [str(executable(*rows[group[0]][:2])), "--ros-args"]
        else:
            argv = [
                str(executable("msbs_bringup", "loop_container")),
                "--nodes",
                ",".join(member(rows[n]) for n in group),
                "--ros-args",
            ]
        merged: dict[str, Value] = {}
        for name in group:
            for k, v in params[name].items():
                if merged.setdefault(k, v) != v:
                    raise RunError(
                        f"{'+'.join(group)}: nodes disagree on {k} "
                        f"({merged[k]!r} vs {v!r}); run them apart"
                    )
        for k, v in merged.items():
            argv += ["-p", f"{k}:={ros_value(v)}"]
        out.append(("+".join(group), argv))
    return out
