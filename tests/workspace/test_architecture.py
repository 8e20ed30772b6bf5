"""The layer rule of docs/architecture.md, checked on every module's imports.

Every `.py` of every package under src/ (the Python package and its launch files; not
setup.py, which only runs setuptools) is parsed with `ast`; each `import`, `from ...
import` (at module level or inside a function, a method or a `try`) and
`importlib.import_module("constant")` is checked against the rule of the importing
module's layer:

- core (msbs, the pure library): the standard library, numpy, scipy, yaml and msbs only;
- graph (msbs_graph): also rclpy and ROS message packages; never a package above it;
- pure (every module of a ROS package but the `*_node.py` ones: today the rig link of
  msbs_rig): like core, plus its own package's pure modules; no rclpy, no ROS message, no
  msbs_graph, never another package's module, never a node module;
- node (`*_node.py`): what its package's pure modules may, plus its own package,
  msbs_graph, rclpy and ROS messages;
- bag (msbs_bag, the bag I/O): the standard library, numpy, yaml, rosbags, msbs, and
  ament_index_python (where the msbs_interfaces .msg files are); no rclpy, no ROS message,
  no msbs_graph; imported by nothing but msbs_report and msbs_bringup;
- report (msbs_report: reports, verdicts, summaries, plots): what bag may, plus
  matplotlib and msbs_bag (but not ament_index_python); imported by nothing but
  msbs_bringup;
- bringup (msbs_bringup): anything; and nothing but msbs_bringup (and tests) imports it.

There are no exceptions: every module keeps the rule.

Each package.xml must also declare what its modules import (a ROS package or a workspace
package by its name, a Python library by its rosdep key), and every workspace package it
declares must really be imported (a stale <depend> draws a layer edge that is not there).

The checker is the plain function `check_tree(src)`: the last tests feed it small package
trees written to a temporary directory, so a broken rule is shown to fail.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import WORKSPACE

SRC = WORKSPACE / "src"

CORE, GRAPH, PURE, NODE, BRINGUP = "core", "graph", "pure", "node", "bringup"
BAG, REPORT = "bag", "report"
# Python libraries (not ROS packages) a core, pure or node module may import.
PURE_LIBS = frozenset({"numpy", "scipy", "yaml"})
# ... a bag module (rosbags reads and writes the bags without rclpy), a report module.
BAG_LIBS = PURE_LIBS | {"rosbags"}
REPORT_LIBS = BAG_LIBS | {"matplotlib"}
# The one ROS package a bag module may import: the ament index, to find the msbs_interfaces
# .msg files its typestore is built from (no rclpy, no message module).
BAG_ROS = frozenset({"ament_index_python"})
LIBS = {BAG: BAG_LIBS, REPORT: REPORT_LIBS}
# Import name -> rosdep key of the Python libraries the packages use; None: installed by
# pip from requirements.txt only (no rosdep key), so no package.xml entry is asked for.
PY_KEYS: dict[str, str | None] = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "rosbags": None,
    "foxglove": None,
}


@dataclass(frozen=True)
class Module:
    """One source file: its package, dotted name, layer and path."""

    package: str
    name: str
    layer: str
    path: Path


@dataclass(frozen=True)
class Import:
    """One imported name of a module and the line it is on."""

    name: str
    line: int


def layer_of(package: str, name: str) -> str:
    """The layer of module `name` of workspace package `package` (see the module doc)."""
    if package == "msbs":
        return CORE
    if package == "msbs_graph":
        return GRAPH
    if package == "msbs_bag":
        return BAG
    if package == "msbs_report":
        return REPORT
    if package == "msbs_bringup":
        return BRINGUP
    return NODE if name.rsplit(".", 1)[-1].endswith("_node") else PURE


def find_modules(src: Path) -> dict[str, Module]:
    """Every module of the workspace packages under `src`, by dotted name."""
    modules: dict[str, Module] = {}
    for xml in sorted(src.glob("*/package.xml")):
        root = xml.parent
        package = root.name
        files = sorted((root / package).rglob("*.py")) if (root / package).is_dir() else []
        for path in files:
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            name = ".".join(parts)
            modules[name] = Module(package, name, layer_of(package, name), path)
        for path in sorted((root / "launch").glob("*.py")):
            name = f"{package}.launch.{path.name.removesuffix('.py').replace('.', '_')}"
            modules[name] = Module(
                package, name, BRINGUP if package == "msbs_bringup" else NODE, path
            )
    return modules


def imports_of(source: str, module: str, is_package: bool = False) -> list[Import]:
    """Every name `source` imports, wherever the statement is (ast.walk: functions too).

    `from a import b` gives `a.b` (the checker resolves it to module a.b if there is one,
    else to a); a relative import is resolved against `module`.
    """
    out: list[Import] = []
    here = module.split(".") if is_package else module.split(".")[:-1]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [Import(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                prefix = ".".join([*base, node.module] if node.module else base)
            else:
                prefix = node.module or ""
            out += [Import(f"{prefix}.{a.name}", node.lineno) for a in node.names]
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            out.append(Import(node.args[0].value, node.lineno))
    return out


def resolve(name: str, modules: dict[str, Module]) -> Module | None:
    """The workspace module `name` is, or is an attribute of (longest dotted prefix)."""
    parts = name.split(".")
    for n in range(len(parts), 0, -1):
        found = modules.get(".".join(parts[:n]))
        if found is not None:
            return found
    return None


def broken_rule(
    importer: Module, name: str, target: Module | None, ros_packages: frozenset[str]
) -> str | None:
    """Why `importer` may not import `name` (resolved to `target`), or None if it may."""
    top = name.split(".")[0]
    if top in sys.stdlib_module_names or top == "__future__":
        return None
    layer = importer.layer
    if layer == BRINGUP:
        return None
    if target is not None:
        if target.package == importer.package and layer in (NODE, GRAPH, CORE, BAG, REPORT):
            return None
        if target.layer == BRINGUP:
            return "nothing but msbs_bringup imports msbs_bringup"
        if target.layer == REPORT:
            return "nothing but msbs_bringup imports msbs_report"
        if target.layer == BAG:
            if layer == REPORT:
                return None
            return "nothing but msbs_report and msbs_bringup import msbs_bag"
        if target.layer == CORE:
            return None
        if target.layer == GRAPH:
            if layer in (GRAPH, NODE):
                return None
            return f"a {layer} module never imports msbs_graph (the rclpy layer)"
        if target.layer == NODE:
            return "only its own package's nodes and msbs_bringup import a node module"
        # target is a pure module of a ROS package (above the library)
        if layer == CORE:
            return "msbs imports only the standard library, numpy, scipy, yaml and msbs"
        if layer == GRAPH:
            return "msbs_graph imports only rclpy, ROS messages and msbs"
        if target.package == importer.package:
            return None
        return f"{importer.package} may use msbs and its own modules, not {target.package}"
    if layer == BAG and top in BAG_ROS:
        return None
    if top in ros_packages:
        if layer in (GRAPH, NODE):
            return None
        return f"a {layer} module is pure: no rclpy, no ROS packages or messages ({top})"
    libs = LIBS.get(layer, PURE_LIBS)
    if top in libs:
        return None
    return f"{top} is not among the libraries a {layer} module may use ({sorted(libs)})"


def check_tree(src: Path, ros_packages: frozenset[str]) -> list[str]:
    """Every import of every module under `src` that breaks the layer rule, as
    `path:line: module (layer) imports name: why`."""
    modules = find_modules(src)
    out: list[str] = []
    for mod in modules.values():
        is_package = mod.path.name == "__init__.py"
        for imp in imports_of(mod.path.read_text(), mod.name, is_package):
            target = resolve(imp.name, modules)
            why = broken_rule(mod, imp.name, target, ros_packages)
            if why:
                out.append(
                    f"{mod.path.relative_to(src)}:{imp.line}: {mod.name} "
                    f"({mod.layer}) imports {imp.name}: {why}"
                )
    return out


def declared(package_xml: Path) -> set[str]:
    """The run-time dependencies a package.xml declares (<depend>, <exec_depend>)."""
    root = ET.parse(package_xml).getroot()
    return {e.text.strip() for tag in ("depend", "exec_depend") for e in root.iter(tag) if e.text}


def check_package_xml(src: Path, ros_packages: frozenset[str]) -> list[str]:
    """Where a package.xml and its package's imports disagree, one line each."""
    modules = find_modules(src)
    workspace = {m.package for m in modules.values()}
    out: list[str] = []
    for xml in sorted(src.glob("*/package.xml")):
        package = xml.parent.name
        deps = declared(xml)
        used: dict[str, str] = {}  # key -> first module that needs it
        for mod in (m for m in modules.values() if m.package == package):
            is_package = mod.path.name == "__init__.py"
            for imp in imports_of(mod.path.read_text(), mod.name, is_package):
                top = imp.name.split(".")[0]
                if top in sys.stdlib_module_names or top in ("__future__", package):
                    continue
                if top in PY_KEYS:
                    key = PY_KEYS[top]
                    if key is not None:
                        used.setdefault(key, mod.name)
                elif top in workspace or top in ros_packages or top in deps:
                    used.setdefault(top, mod.name)  # (a declared ROS package not installed)
                else:
                    used.setdefault(f"?{top}", mod.name)
        for k in sorted(set(used) - deps):
            if k.startswith("?"):
                out.append(
                    f"{package}: {used[k]} imports {k[1:]}: neither a ROS package "
                    "nor a library of PY_KEYS (add it there and to package.xml)"
                )
            else:
                out.append(f"{package}: {used[k]} imports {k}, not declared in package.xml")
        # msbs_bringup starts every package's executables by name (processes.py, the
        # launch file): a dependency no import shows, so only the others are held to it.
        if package != "msbs_bringup":
            out += [
                f"{package}: package.xml declares {k}, which no module of it imports"
                for k in sorted((deps & workspace) - set(used))
            ]
    return out


def _ros_packages() -> frozenset[str]:
    """Every ROS package of the environment (the ament index), the workspace's too."""
    from ament_index_python.packages import get_packages_with_prefixes

    return frozenset(get_packages_with_prefixes())


# ------------------------------------------------------------------- the real workspace


def test_the_workspace_has_every_layer() -> None:
    layers = {m.layer for m in find_modules(SRC).values()}
    assert layers == {CORE, GRAPH, PURE, NODE, BAG, REPORT, BRINGUP}, layers
    assert {"rclpy", "msbs_interfaces", "std_msgs"} <= _ros_packages()


def test_every_module_keeps_the_layer_rule() -> None:
    broken = check_tree(SRC, _ros_packages())
    assert not broken, "layer rule broken (docs/architecture.md):\n" + "\n".join(broken)


def test_every_package_xml_declares_what_its_package_imports() -> None:
    wrong = check_package_xml(SRC, _ros_packages())
    assert not wrong, "package.xml and imports disagree:\n" + "\n".join(wrong)


# Held to every flag of mypy --strict, with no module of theirs relaxed (issue 23, item 7).
LIBRARY = frozenset({"msbs", "msbs_graph"})


def test_the_lint_configs_know_every_package_and_node() -> None:
    # mypy.ini checks every package, holds the pure library and the rclpy layer to every
    # flag of --strict (issue 23, item 7) and the nodes of the strict packages to mypy's
    # defaults by name; ruff sorts every package as first-party. A package or node added
    # without them would be checked wrongly, not fail.
    import configparser
    import tomllib

    modules = find_modules(SRC).values()
    packages = {m.package for m in modules}
    mypy = configparser.ConfigParser()
    mypy.read(WORKSPACE / "mypy.ini")
    listed = {p.strip() for p in mypy["mypy"]["packages"].split(",")}
    assert listed == packages, listed ^ packages
    strict = next(s for s in mypy.sections() if s.startswith("mypy-msbs.*"))
    strict_packages = {p.strip().removesuffix(".*") for p in strict[5:].split(",")}
    assert LIBRARY <= strict_packages, strict_packages
    assert mypy[strict]["disallow_untyped_calls"] == "True"
    relaxing = [s for s in mypy.sections() if mypy[s].get("disallow_untyped_defs") == "False"]
    loosened = [m for s in relaxing for m in s[5:].split(",") if m.split(".")[0] in LIBRARY]
    assert not loosened, f"mypy.ini relaxes {loosened}: the library and msbs_graph are strict"
    relaxed = next(s for s in mypy.sections() if "_node" in s)
    nodes = {m.name for m in modules if m.layer == NODE and m.package in strict_packages}
    assert set(relaxed[5:].split(",")) == nodes
    ruff = tomllib.loads((WORKSPACE / "ruff.toml").read_text())
    first_party = set(ruff["lint"]["isort"]["known-first-party"])
    assert packages | {"msbs_interfaces"} == first_party, first_party ^ packages


# --------------------------------------------------------- the checker on broken trees

ROS = frozenset({"rclpy", "std_msgs", "msbs_interfaces", "ament_index_python"})


def _tree(tmp: Path, files: dict[str, str], depends: dict[str, list[str]] | None = None) -> Path:
    """A src/ tree of `files` ('pkg/module.py' -> source) with a package.xml each."""
    depends = depends or {}
    for rel, text in files.items():
        package = rel.split("/")[0]
        path = tmp / package / package / rel.split("/", 1)[1]
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
        (tmp / package / package / "__init__.py").touch()
        deps = "".join(f"<depend>{d}</depend>" for d in depends.get(package, []))
        (tmp / package / "package.xml").write_text(
            f"<package format='3'><name>{package}</name>{deps}</package>"
        )
    return tmp


GOOD = {
    "msbs/plant/force.py": "import numpy\nfrom scipy import signal\n",
    "msbs_graph/qos.py": "from rclpy.qos import QoSProfile\nfrom msbs import force\n",
    "msbs/plant/model.py": "from msbs.plant.force import ForceLaw\nfrom . import sensors\n",
    "msbs/plant/sensors.py": "import math\n",
    "msbs_plant/plant_node.py": (
        "from msbs_graph import qos\nfrom msbs_interfaces.msg import X\n"
        "from msbs.plant.model import Plant\n"
    ),
    "msbs/loop/stability.py": "from msbs.plant.model import Plant\n",
    "msbs_controller/controller_node.py": (
        "from msbs.loop.check import check\nfrom msbs_graph import qos\n"
    ),
    "msbs_bag/writer.py": (
        "from rosbags.rosbag2 import Writer\nimport yaml\nfrom msbs.plant.force import F\n"
        "def f():\n    from ament_index_python.packages import get_package_share_directory\n"
    ),
    "msbs_report/report.py": (
        "import msbs_bag as bag\nimport matplotlib.pyplot\nfrom msbs.loop.stability import S\n"
        "from . import verdict\n"
    ),
    "msbs_report/verdict.py": "import numpy\n",
    "msbs_bringup/cli.py": (
        "from msbs_plant import plant_node\nimport matplotlib\nfrom msbs_report import report\n"
        "from msbs_bag.writer import BagWriter\n"
    ),
}


def test_the_checker_passes_a_tree_that_keeps_the_rule(tmp_path: Path) -> None:
    assert check_tree(_tree(tmp_path, GOOD), ROS) == []


@pytest.mark.parametrize(
    ("path", "source", "why"),
    [
        # A core importing rclpy, inside a function, where a glance at the top misses it.
        ("msbs/runtime/timing.py", "def f():\n    import rclpy\n", "pure: no rclpy"),
        (
            "msbs/params.py",
            "from msbs_graph.qos import QoSProfile\n",
            "never imports msbs_graph",
        ),
        ("msbs/topics.py", "import matplotlib.pyplot\n", "matplotlib is not among"),
        ("msbs/loop/lockstep.py", "from msbs_plant import plant\n", "msbs imports only"),
        # A controller importing the rig stack, a ROS message, the graph layer, a node.
        ("msbs/control/dfcf.py", "from msbs_rig.link import Link\n", "msbs imports only"),
        ("msbs/control/dfcf.py", "from msbs_interfaces.msg import X\n", "no ROS packages"),
        ("msbs/control/dfcf.py", "import msbs_graph\n", "never imports msbs_graph"),
        ("msbs/control/dfcf.py", "from msbs_plant import plant_node\n", "node module"),
        ("msbs_controller/controller_node.py", "from msbs_rig import link\n", "not msbs_rig"),
        ("msbs_graph/wire.py", "from msbs_rig.link import Link\n", "msbs_graph imports only"),
        ("msbs_rig/link.py", "from msbs_plant import model\n", "not msbs_plant"),
        (
            "msbs_plant/plant_node.py",
            "import importlib\nimportlib.import_module('msbs_bringup.cli')\n",
            "nothing but msbs_bringup",
        ),
        # A relative import, resolved: a pure module importing its own package's node.
        ("msbs_rig/link.py", "from .bridge_node import BridgeNode\n", "node module"),
        ("msbs_rig/link.py", "from msbs_bringup import cli\n", "nothing but msbs_bringup"),
        # The bag and report layers: no rclpy, no graph layer, and only those above use them.
        ("msbs_bag/writer.py", "import rclpy\n", "pure: no rclpy"),
        ("msbs_bag/writer.py", "import matplotlib\n", "matplotlib is not among"),
        ("msbs_bag/writer.py", "from msbs_report import report\n", "imports msbs_report"),
        ("msbs_bag/writer.py", "from msbs_plant import plant_node\n", "node module"),
        ("msbs_report/report.py", "from msbs_bringup import cli\n", "nothing but msbs_bringup"),
        ("msbs_report/report.py", "from msbs_graph import qos\n", "never imports msbs_graph"),
        ("msbs_report/report.py", "import ament_index_python\n", "no ROS packages"),
        ("msbs/params.py", "import msbs_bag\n", "import msbs_bag"),
        ("msbs_graph/qos.py", "from msbs_bag import writer\n", "import msbs_bag"),
        ("msbs_plant/plant_node.py", "from msbs_report.report import R\n", "imports msbs_report"),
        ("msbs_rig/link.py", "from msbs_report import verdict\n", "imports msbs_report"),
    ],
)
def test_the_checker_fails_on_a_wrong_import(
    tmp_path: Path, path: str, source: str, why: str
) -> None:
    files = {
        **GOOD,
        "msbs_rig/link.py": "",
        "msbs_rig/bridge_node.py": "",
        "msbs/control/dfcf.py": "",
        "msbs_controller/controller_node.py": "",
        path: source,
    }
    broken = check_tree(_tree(tmp_path, files), ROS)
    assert len(broken) == 1, broken
    assert broken[0].startswith(f"{path.split('/')[0]}/{path}:"), broken
    assert why in broken[0], broken


def test_the_package_xml_check_finds_a_missing_and_a_stale_depend(tmp_path: Path) -> None:
    src = _tree(
        tmp_path,
        GOOD,
        {
            "msbs": ["python3-numpy", "python3-scipy"],
            "msbs_graph": ["rclpy", "msbs"],
            "msbs_plant": ["msbs", "msbs_graph", "msbs_interfaces"],
            "msbs_controller": ["msbs", "msbs_graph"],
            "msbs_bag": ["python3-yaml", "msbs", "ament_index_python"],
            "msbs_report": ["msbs_bag", "msbs", "python3-numpy", "python3-matplotlib"],
            "msbs_bringup": ["msbs_plant", "msbs_bag", "msbs_report", "python3-matplotlib"],
        },
    )
    assert check_package_xml(src, ROS) == []
    (src / "msbs_controller" / "package.xml").write_text(
        "<package format='3'><depend>msbs_graph</depend><depend>msbs_rig</depend></package>"
    )
    (src / "msbs_rig" / "msbs_rig").mkdir(parents=True)
    (src / "msbs_rig" / "msbs_rig" / "__init__.py").touch()
    (src / "msbs_rig" / "package.xml").write_text("<package format='3'/>")
    assert check_package_xml(src, ROS) == [
        "msbs_controller: msbs_controller.controller_node imports msbs, not declared in "
        "package.xml",
        "msbs_controller: package.xml declares msbs_rig, which no module of it imports",
    ]
