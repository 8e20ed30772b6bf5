"""The layer rule of docs/architecture.md for the tests: no test of a lower layer imports
a higher one.

`tests/<package>/` tests that package, and its modules keep that package's rule as if they
were its nodes (tests/workspace/test_architecture.py): tests/msbs imports only the library
(and numpy, scipy, yaml); tests/msbs_bag what the bag layer may (rosbags, no rclpy);
tests/msbs_graph also rclpy and ROS messages; tests/msbs_plant, tests/msbs_estimator,
tests/msbs_controller, tests/msbs_balance and tests/msbs_rig also their own package's
nodes, never another package's node, never msbs_bringup. A test that runs several
packages' nodes together is an integration test: it lives in tests/graph, which, like
tests/msbs_bringup and tests/workspace, may import anything. Every test may
also import pytest, hypothesis, conftest (the session's fixtures), the test modules beside
it and the shared modules at tests/ (bag_messages, rig_doubles, bridge_harness); what a
shared module imports counts as imported by each test that imports it (so a shared module
cannot carry a higher layer into a lower test directory).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

from conftest import WORKSPACE
from test_architecture import (
    BAG,
    CORE,
    GRAPH,
    NODE,
    Import,
    Module,
    _ros_packages,
    broken_rule,
    find_modules,
    imports_of,
    resolve,
)

TESTS = WORKSPACE / "tests"
# The rule each package's test directory keeps: its package's, at the node layer (a test
# may spin its own package's nodes).
TEST_LAYER = {
    "msbs": CORE,
    "msbs_bag": BAG,
    "msbs_graph": GRAPH,
    "msbs_plant": NODE,
    "msbs_estimator": NODE,
    "msbs_controller": NODE,
    "msbs_balance": NODE,
    "msbs_rig": NODE,
}
# Integration tests, the bringup's and the workspace's: anything.
FREE = frozenset({"graph", "msbs_bringup", "workspace"})
TEST_LIBS = frozenset({"pytest", "hypothesis", "conftest"})


def reached(
    path: Path, name: str, beside: set[str], shared: dict[str, Path], seen: frozenset[str]
) -> Iterator[tuple[Import, tuple[str, ...]]]:
    """Every import module `path` (dotted `name`) makes that a test directory's rule
    judges, with the shared modules it went through: its own (through nothing), and, for
    each shared module at tests/ it imports (`shared`, by name; not one of `seen`), that
    module's, transitively, at the importing line (through `tests/x.py:line`, ...).
    pytest, hypothesis, conftest and the test modules `beside` it are left out."""
    for imp in imports_of(path.read_text(), name):
        top = imp.name.split(".")[0]
        if top in TEST_LIBS or top in beside or top in seen:
            continue
        if top not in shared:
            yield imp, ()
            continue
        for inner, through in reached(shared[top], top, set(), shared, seen | {top}):
            yield Import(inner.name, imp.line), (f"tests/{top}.py:{inner.line}", *through)


def check_tests(tests: Path, src: Path, ros_packages: frozenset[str]) -> list[str]:
    """Every import of a test module under `tests` that breaks its directory's rule, as
    `path:line: imports name: why` (`path:line: imports name (through tests/x.py:line):
    why` for one a shared module at tests/ makes), and every test directory of no known
    rule."""
    modules = find_modules(src)
    shared = {p.stem: p for p in tests.glob("*.py")}
    out: list[str] = []
    for d in sorted(p for p in tests.iterdir() if p.is_dir() and not p.name.startswith(("_", "."))):
        if d.name in FREE:
            continue
        layer = TEST_LAYER.get(d.name)
        if layer is None:
            out.append(f"tests/{d.name}: no rule for this directory (TEST_LAYER or FREE)")
            continue
        beside = {p.stem for p in d.rglob("*.py")}
        for path in sorted(d.rglob("*.py")):
            me = Module(d.name, f"{d.name}.{path.stem}", layer, path)
            for imp, through in reached(path, me.name, beside, shared, frozenset()):
                why = broken_rule(me, imp.name, resolve(imp.name, modules), ros_packages)
                if why:
                    rel = path.relative_to(tests.parent)
                    how = f" (through {', '.join(through)})" if through else ""
                    out.append(f"{rel}:{imp.line}: imports {imp.name}{how}: {why}")
    return out


def test_no_test_of_a_lower_layer_imports_a_higher_one() -> None:
    broken = check_tests(TESTS, WORKSPACE / "src", _ros_packages())
    assert not broken, "test layer rule broken (docs/architecture.md):\n" + "\n".join(broken)


def test_the_checker_fails_on_a_test_that_reaches_up(tmp_path: Path) -> None:
    src = tmp_path / "src"
    for rel in (
        "msbs/msbs/loop/simulator.py",
        "msbs_estimator/msbs_estimator/estimator_node.py",
        "msbs_controller/msbs_controller/controller_node.py",
        "msbs_bringup/msbs_bringup/cli.py",
    ):
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        (src / rel).write_text("")
        (src / rel.split("/")[0] / "package.xml").write_text("<package format='3'/>")
    tests = tmp_path / "tests"
    files = {
        "msbs/test_ok.py": "import numpy\nimport pytest\nfrom msbs.loop import simulator\n",
        "msbs/test_up.py": "from msbs_bringup import cli\n",
        "msbs_controller/test_ok.py": "import rclpy\nfrom msbs_controller import controller_node\n",
        "msbs_controller/test_up.py": "from msbs_estimator.estimator_node import E\n",
        "graph/test_all.py": "from msbs_bringup import cli\nfrom msbs_plant import plant_node\n",
        "elsewhere/test_x.py": "",
        # Shared modules at tests/: what they import counts in each test that uses them.
        "doubles.py": "import numpy\nfrom helpers import run\n",
        "helpers.py": "import pytest\n\nfrom doubles import x\nfrom msbs_bringup import cli\n",
        "msbs/test_shared.py": "from doubles import thing\n",
        "graph/test_shared.py": "from helpers import run\n",
    }
    for rel, text in files.items():
        (tests / rel).parent.mkdir(parents=True, exist_ok=True)
        (tests / rel).write_text(text)
    broken = check_tests(tests, src, frozenset({"rclpy"}))
    assert len(broken) == 4, broken
    assert broken[0] == "tests/elsewhere: no rule for this directory (TEST_LAYER or FREE)"
    # Through two shared modules (and their cycle, which ends), at the test's line.
    assert broken[1].startswith(
        "tests/msbs/test_shared.py:1: imports msbs_bringup.cli "
        "(through tests/doubles.py:2, tests/helpers.py:4): nothing but msbs_bringup"
    )
    assert broken[2].startswith("tests/msbs/test_up.py:1: imports msbs_bringup.cli: nothing")
    assert broken[3].startswith("tests/msbs_controller/test_up.py:1: imports msbs_estimator")
    assert "node module" in broken[3]
