"""One list per kind (issue 23, item 6): every place that offers an estimator or a
controller by name reads the one list of its kind, msbs.estimation.params.ESTIMATORS and
msbs.control.params.CONTROLLERS (CONTRIBUTING.md, "Adding an estimator or a controller").

The places: the `msbs` commands' choices (--controller of sim, run, replay and analyze,
balance-accuracy's --estimator) and their help's texts, the `estimator` parameter as the
parameter files and --set check it, the node registry's tables (the estimator node's
parameter), docs/graph.md's parameter table, the factory and the linearised loop.
`differences` names each place that disagrees with a list; the drift tests show it names
them when the list gains an entry the places never saw."""

from __future__ import annotations

import argparse
import importlib
import re
from collections.abc import Sequence
from pathlib import Path

import pytest

from msbs.control import params as control_params
from msbs.control.params import CONTROLLERS
from msbs.estimation import params as estimation_params
from msbs.estimation.estimators import EstimatorSettings, make_estimator
from msbs.estimation.params import ESTIMATORS, EstimatorKind
from msbs.loop import stability
from msbs.loop.simulator import SIM_CONTROLLERS, settings
from msbs.loop.step import Loop
from msbs.params import ParamError
from msbs_bringup import cli, params_file
from msbs_bringup.node_registry import node_tables
from msbs_report import choices

GRAPH_MD = Path(__file__).resolve().parents[2] / "docs" / "graph.md"


def parsers() -> dict[str, argparse.ArgumentParser]:
    """Every `msbs` sub-command's parser, built as `msbs` builds it (msbs_bringup.cli)."""
    out = {}
    for name, path in cli.COMMANDS.items():
        module, _, attr = path.partition(":")
        mod = importlib.import_module(module)
        mod = getattr(mod, attr) if attr else mod
        p = argparse.ArgumentParser(prog=f"msbs {name}", epilog=getattr(mod, "EPILOG", None))
        mod.add_arguments(p)
        out[name] = p
    return out


def choices_of(p: argparse.ArgumentParser, dest: str) -> list[str]:
    """The choices of the option that sets `dest`."""
    (action,) = [a for a in p._actions if a.dest == dest]  # argparse: no public lookup
    assert action.choices is not None, dest
    return list(action.choices)


def docs_row(node: str, name: str) -> list[str]:
    """The cells of parameter `name`'s row in docs/graph.md's table of `node`."""
    text = GRAPH_MD.read_text()
    start = text.index(f"\n#### `{node}`\n")
    end = text.index("\n#### ", start + 1)
    for line in text[start:end].splitlines():
        if line.startswith(f"| `{name}` |"):
            return [c.strip() for c in line.strip().strip("|").split("|")]
    raise AssertionError(f"docs/graph.md, {node}: no row for {name}")


def _params_file_takes(tmp: Path, name: str) -> bool:
    """Whether a parameter file setting estimator: `name` passes msbs run's checks."""
    f = tmp / f"estimator-{name}.yaml"
    f.write_text(f"/**:\n  ros__parameters:\n    estimator: {name}\n")
    tables = node_tables()
    try:
        params_file.load(str(f), tables)
    except ParamError:
        return False
    return True


def estimator_differences(names: Sequence[str], tmp: Path) -> list[str]:
    """The places whose estimators are not `names`, each said with what it has."""
    spec = node_tables()["disturbance_estimator"]["estimator"]
    found = {
        "the estimator node's parameter (registry)": list(spec.choices),
        "the loop table's parameter (--set, msbs sim)": list(
            estimation_params.ESTIMATOR_PARAMS["estimator"].choices
        ),
        "msbs balance-accuracy --estimator": choices_of(parsers()["balance-accuracy"], "estimator"),
        "docs/graph.md's table": docs_row("disturbance_estimator", "estimator")[4]
        .removeprefix("one of ")
        .split(", "),
        "parameter files": [n for n in names if _params_file_takes(tmp, n)],
    }
    return [f"{where}: {got}" for where, got in found.items() if got != list(names)]


def controller_differences(names: Sequence[str], graph: Sequence[str]) -> list[str]:
    """The places whose controllers are not `names` (every one) or `graph` (those the
    ROS graph runs), each said with what it has."""
    cmd = parsers()
    every = {
        "msbs sim --controller": choices_of(cmd["sim"], "controller"),
        "msbs analyze --controllers": choices_of(cmd["analyze"], "controllers"),
        "the offline loop (SIM_CONTROLLERS)": list(SIM_CONTROLLERS),
        "the help's texts (msbs_report.choices)": list(choices.CONTROLLER_TEXT),
        "msbs sim's help": re.findall(r"^  (\S+) ", _controllers_part(cmd["sim"]), re.M),
    }
    graph_only = {
        "msbs run --controller": choices_of(cmd["run"], "controller"),
        "msbs replay --controller": choices_of(cmd["replay"], "controller"),
        "the graph's modes (CONTROLLER_MODES)": list(control_params.CONTROLLER_MODES),
    }
    out = [f"{w}: {got}" for w, got in every.items() if got != list(names)]
    return out + [f"{w}: {got}" for w, got in graph_only.items() if got != list(graph)]


def _controllers_part(p: argparse.ArgumentParser) -> str:
    """The help epilog's lines between "controllers:" and the next heading."""
    text = p.epilog or ""
    part = text[text.index("controllers:\n") + len("controllers:\n") :]
    return "\n".join(line for line in re.split(r"\n(?=\S)", part)[:1])


def test_every_estimator_place_is_the_one_list(tmp_path: Path) -> None:
    names = [k.name for k in ESTIMATORS]
    assert names == ["td", "leso"]  # what the paper and the LESO give today
    assert estimator_differences(names, tmp_path) == []


def test_every_controller_place_is_the_one_list() -> None:
    names = [m.name for m in CONTROLLERS]
    graph = [m.name for m in CONTROLLERS if not m.offline]
    assert graph and set(graph) < set(names)  # the oracle is offline only
    assert controller_differences(names, graph) == []


def test_each_estimator_is_built_and_linearised_from_its_entry() -> None:
    for kind in ESTIMATORS:
        est = make_estimator(EstimatorSettings.from_table("paper-sim", {"estimator": kind.name}))
        assert type(est).name == kind.name
        assert kind.text in estimation_params.ESTIMATOR_PARAMS["estimator"].description
        for name in kind.tuning:  # its tuning is among the estimator's specs
            assert name in estimation_params.ESTIMATOR_PARAMS, (kind.name, name)
        loop = Loop.from_values(settings("paper-sim", "none", "pid", {"estimator": kind.name}))
        refs = stability.state_refs(loop)
        assert len(refs) == 7 + len(est.states()) > 7  # the loop's 7 and the estimator's own


def test_each_controller_sets_known_choices_and_has_its_text() -> None:
    est = estimation_params.ESTIMATOR_PARAMS["estimator"]
    comp = control_params.CONTROLLER_PARAMS["compensation"]
    assert docs_row("controller", "compensation")[4].startswith(comp.range_text())
    for m in CONTROLLERS:
        assert m.values["estimator"] in est.choices, m.name
        assert m.values["compensation"] in comp.choices, m.name
        assert choices.CONTROLLER_TEXT[m.name] == m.text
        values = settings("rig", "none", m.name)  # every value its entry sets is a spec's
        assert values["controller"] == m.name


def test_an_unknown_estimator_is_refused_naming_the_list() -> None:
    with pytest.raises(ValueError, match="allowed td, leso"):
        estimation_params.estimator_kind("kalman")
    with pytest.raises(ParamError, match="one of td, leso"):
        settings("paper-sim", "none", "pid", {"estimator": "kalman"})


def test_a_new_estimator_only_in_the_list_is_named_everywhere_it_is_missing(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Drift: the one list gains `kalman`, the places (built from the list before) do not
    have it: each of them is named."""
    extra = EstimatorKind("kalman", "msbs.estimation.estimators:TdEstimator", (), "a Kalman")
    monkeypatch.setattr(estimation_params, "ESTIMATORS", (*ESTIMATORS, extra))
    names = [k.name for k in estimation_params.ESTIMATORS]
    found = "\n".join(estimator_differences(names, tmp_path))
    for where in ("registry", "--set", "balance-accuracy", "docs/graph.md", "parameter files"):
        assert where in found, (where, found)


def test_a_new_controller_only_in_the_list_is_named_everywhere_it_is_missing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Drift: CONTROLLERS gains `hinf` after the places were built from it."""
    extra = control_params.ControllerMode("hinf", {"estimator": "td"}, "an H-infinity law")
    monkeypatch.setattr(control_params, "CONTROLLERS", (*CONTROLLERS, extra))
    names = [m.name for m in control_params.CONTROLLERS]
    graph = [m.name for m in control_params.CONTROLLERS if not m.offline]
    found = "\n".join(controller_differences(names, graph))
    for where in ("sim --controller", "analyze", "SIM_CONTROLLERS", "texts", "run", "replay"):
        assert where in found, (where, found)


def test_a_text_kept_beside_the_list_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    """Drift the other way: a place with a name the list does not have."""
    monkeypatch.setitem(choices.CONTROLLER_TEXT, "hinf", "an H-infinity law")
    names = [m.name for m in CONTROLLERS]
    graph = [m.name for m in CONTROLLERS if not m.offline]
    assert controller_differences(names, graph) == [
        f"the help's texts (msbs_report.choices): {[*names, 'hinf']}"
    ]
