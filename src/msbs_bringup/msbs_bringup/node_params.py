"""Parameter composition: from `msbs sim`'s settings to each node's parameters, to the
command line of each process of a layout (as `ros2 run` starts it), and to a parameter
file (`msbs run --write-params`, read back by msbs_bringup.params_file)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

import yaml

from msbs.loop.simulator import ALL_PARAMS
from msbs.params import PRESETS, ParamError, ParamTable, Value, did_you_mean
from msbs_bringup.node_registry import graph_layout, graph_nodes, member, node_tables
from msbs_bringup.processes import RunError, executable
from msbs_graph.parameters import ros_value

__all__ = ["commands", "node_parameters", "params_yaml"]


def node_parameters(
    values: dict[str, object],
    extra: dict[str, object] | None = None,
    full: bool = False,
    rig: bool = False,
    keep: Iterable[str] = (),
    per_node: Mapping[str, Mapping[str, Value]] | None = None,
    tables: Mapping[str, ParamTable] | None = None,
) -> dict[str, dict[str, Value]]:
    """Per node, the parameters that differ from the node's preset defaults (plus the
    preset, and the names in `keep` even at their default, such as what the user --set:
    a lockstep node takes thread_priority only when given; every parameter if `full`):
    what `--ros-args -p` gets, or `parameter_overrides` in-process.

    `values` is a `simulator.settings()` dict; `extra` holds node-only parameters
    (lockstep, executor, stale_timeout, ...), each validated by the spec of a node that
    declares it. `rig`: the rig's graph (the hardware bridge for plant_sim and ccd_sensor).
    `per_node`: values for one node alone (a params file's own sections), over the rest.
    `tables`: the nodes' tables (node name -> table; the 6-DOF graph's), else `rig`'s."""
    tables = node_tables(rig) if tables is None else tables
    preset = str(values["preset"])
    extra = dict(extra or {})
    per_node = per_node or {}
    for name in extra:
        if not any(name in t for t in tables.values()):
            declared = {n for t in tables.values() for n in t.names()}
            known = sorted(declared - set(ALL_PARAMS.names()))
            # The close names among all a run takes, the model's too: `k_pp` is a
            # mistyped k_p (ParamTable.__getitem__ says it so for msbs sim).
            raise ParamError(
                f"unknown parameter {name!r}"
                f"{did_you_mean(name, declared | set(ALL_PARAMS.names()))}; besides the "
                f"model's, the nodes take: {', '.join(known)}"
            )
    out: dict[str, dict[str, Value]] = {}
    for node, table in tables.items():
        params: dict[str, Value] = {"preset": preset}
        own = per_node.get(node, {})
        for s in table:
            if s.name in own:
                v = s.check(own[s.name])
            elif s.name in extra:
                v = s.check(extra[s.name])
            elif s.name in values:
                v = s.check(values[s.name])
            elif full:
                v = s.default_for(preset)
            else:
                continue
            if full or v != s.default_for(preset) or s.name in keep or s.name in own:
                params[s.name] = v
        out[node] = params
    return out


def params_yaml(
    params: dict[str, dict[str, Value]],
    title: str,
    tables: Mapping[str, ParamTable] | None = None,
    unset: Mapping[str, str] | None = None,
) -> str:
    """A `--params-file` document with one section per node, each value followed by its
    spec's unit and range as a comment (`tables`: node name -> its table). The names in
    `unset` are written as comments, with that note: left to the reader's own choice
    (msbs run's scheduling), so the file does not fix them."""
    lines = [
        f"# {title}",
        "# Written by msbs run --write-params; read by msbs run and msbs sim --params-file",
        "# and by ros2 launch msbs_bringup msbs.launch.py params_file:=... (docs/params-file.md).",
        "# After each value: its unit and allowed range.",
    ]
    unset = unset or {}
    for node, values in params.items():
        table = (tables or {}).get(node)
        lines += [f"{node}:", "  ros__parameters:"]
        for name, value in values.items():
            text = yaml.safe_dump({name: value}, default_flow_style=False, width=10**6).strip()
            if "\n" in text:  # never for a msbs value; a second line would break the layout
                raise ValueError(f"{node}: {name}={value!r} does not fit on one line")
            note = table[name].range_text() if table is not None and name in table else ""
            if name == "preset":
                note = f"one of {', '.join(PRESETS)}: picks every other default"
            if name in unset:
                lines.append(f"    # {text}  # {note}; {unset[name]}")
            else:
                lines.append(f"    {text}" + (f"  # {note}" if note else ""))
    return "\n".join(lines) + "\n"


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
