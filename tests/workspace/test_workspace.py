"""The workspace itself: built packages, installed executables, messages on the wire,
and the setup tooling (scripts/) that produces them."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import math
import os
import random
import re
import shutil
import subprocess
import sys
import uuid
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from conftest import WORKSPACE

SRC = WORKSPACE / "src"
INSTALL = WORKSPACE / "install"
PACKAGES = [
    "msbs_interfaces",
    "msbs",
    "msbs_graph",
    "msbs_plant",
    "msbs_rig",
    "msbs_estimator",
    "msbs_controller",
    "msbs_balance",
    "msbs_bag",
    "msbs_report",
    "msbs_bringup",
]
PYTHON_PACKAGES = PACKAGES[1:]
# The executables other packages, launch files and the README rely on.
REQUIRED_EXECUTABLES = {
    "msbs_plant": {"plant_sim", "ccd_sensor"},
    "msbs_rig": {"hardware_bridge", "rig_emulator"},
    "msbs_estimator": {"disturbance_estimator"},
    "msbs_controller": {"dfcf_controller"},
    "msbs_balance": {"balance"},
    "msbs_bringup": {"msbs", "recorder"},
}
MESSAGE_NAMES = sorted(p.stem for p in (SRC / "msbs_interfaces" / "msg").glob("*.msg"))


def _load_script(name: str) -> ModuleType:
    path = WORKSPACE / "scripts" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"msbs_scripts_{name}", path)
    assert spec is not None and spec.loader is not None, f"cannot load {path}"
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def declared_console_scripts(setup_py: Path) -> dict[str, str]:
    """Return {executable: 'module:function'} from the console_scripts of a setup.py ({} for
    a package without entry points)."""
    tree = ast.parse(setup_py.read_text(), filename=str(setup_py))
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            entry_points = ast.literal_eval(node.value)
            scripts = {}
            for spec in entry_points.get("console_scripts", []):
                name, _, target = (part.strip() for part in spec.partition("="))
                scripts[name] = target
            return scripts
    return {}  # a library package (msbs, msbs_graph): no executables


# --- packages and executables in install/ ------------------------------------


def test_all_messages_are_built_and_installed() -> None:
    assert MESSAGE_NAMES, "no .msg files found in src/msbs_interfaces/msg"
    installed = sorted(p.stem for p in (INSTALL / "share/msbs_interfaces/msg").glob("*.msg"))
    assert installed == MESSAGE_NAMES
    msg_module = importlib.import_module("msbs_interfaces.msg")
    # Not resolved: with --symlink-install the file links on into build/.
    assert Path(os.path.abspath(msg_module.__file__)).is_relative_to(INSTALL.resolve())
    for name in MESSAGE_NAMES:
        assert hasattr(msg_module, name), f"msbs_interfaces.msg has no {name}"


@pytest.mark.parametrize("package", PACKAGES)
def test_ament_index_finds_package_in_install(package: str) -> None:
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    assert Path(get_package_prefix(package)).resolve() == INSTALL.resolve()
    share = Path(get_package_share_directory(package))
    installed_xml = (share / "package.xml").read_text()
    assert installed_xml == (SRC / package / "package.xml").read_text()


def test_environment_chains_install_over_venv_prefix() -> None:
    from ament_index_python.packages import get_package_prefix

    prefixes = [Path(p).resolve() for p in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep) if p]
    venv = Path(sys.prefix).resolve()
    assert INSTALL.resolve() in prefixes and venv in prefixes
    assert prefixes.index(INSTALL.resolve()) < prefixes.index(venv), "install/ must overlay"
    assert Path(get_package_prefix("rclpy")).resolve() == venv


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_package_declares_required_executables(package: str) -> None:
    scripts = declared_console_scripts(SRC / package / "setup.py")
    missing = REQUIRED_EXECUTABLES.get(package, set()) - scripts.keys()
    assert not missing, f"{package}/setup.py does not declare {sorted(missing)}"
    for name, target in scripts.items():
        assert re.fullmatch(rf"{package}\.[\w.]+:\w+", target), f"{name} = {target!r}"


@pytest.mark.parametrize("package", PYTHON_PACKAGES)
def test_declared_executables_installed_for_ros2_run(package: str) -> None:
    lib_dir = INSTALL / "lib" / package
    for name in declared_console_scripts(SRC / package / "setup.py"):
        exe = lib_dir / name
        assert exe.is_file(), f"{exe} missing (ros2 run {package} {name} would fail)"
        assert os.access(exe, os.X_OK), f"{exe} is not executable"
        shebang = exe.read_text().splitlines()[0]
        interpreter = shebang.removeprefix("#!").split()[0]
        assert os.access(interpreter, os.X_OK), f"{exe} runs missing interpreter {interpreter}"


def test_documented_activation_puts_every_executable_on_path() -> None:
    # The README's two lines, in a clean login-like environment (not scripts/in-env):
    # each package's colcon.pkg hook puts its install/lib/<pkg>/ on PATH.
    names = {n: p for p in PYTHON_PACKAGES for n in declared_console_scripts(SRC / p / "setup.py")}
    script = (
        'set -e; cd "$1"; shift; source .venv/bin/activate; source install/setup.bash; '
        'for n in "$@"; do printf \'%s=%s\\n\' "$n" "$(command -v "$n")"; done; '
        "msbs --help"
    )
    env = {"HOME": os.environ.get("HOME", "/tmp"), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run(
        ["bash", "-c", script, "bash", str(WORKSPACE), *names],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    found = dict(
        line.split("=", 1)
        for line in proc.stdout.splitlines()
        if "=" in line and line.split("=", 1)[0] in names
    )
    for name, package in names.items():
        assert Path(found.get(name, "")) == INSTALL / "lib" / package / name, (name, found)
    assert "usage: msbs" in proc.stdout


def test_bringup_installs_its_config_and_launch_files() -> None:
    src, share = SRC / "msbs_bringup", INSTALL / "share" / "msbs_bringup"
    for sub, pattern in (("config", "*.yaml"), ("launch", "*.launch.py")):
        expected = sorted(p.name for p in (src / sub).glob(pattern))
        installed = sorted(p.name for p in (share / sub).glob(pattern))
        assert installed == expected, f"share/msbs_bringup/{sub} differs from src"


# --- every message type through a publisher and a subscription -----------------


def _field_value(field: str, ros_type: str, rng: random.Random) -> Any:
    """A non-default value of a rosidl field type, exact after serialisation."""
    if ros_type in ("double", "float"):
        return rng.randrange(-4000, 4000) / 8.0 or 0.125  # exact in float32 too
    if ros_type == "boolean":
        return True
    if ros_type in ("uint8", "octet", "byte", "char"):
        return rng.randrange(1, 256) if ros_type != "octet" else bytes([rng.randrange(1, 256)])
    if m := re.fullmatch(r"(u?)int(8|16|32|64)", ros_type):
        bits = int(m.group(2))
        if m.group(1):
            return (1 << bits) - 1 - rng.randrange(16)  # near the top of the unsigned range
        return -(1 << (bits - 1)) + rng.randrange(16)
    if ros_type == "string" or ros_type.startswith("string<"):
        return f"{field}-µ{rng.randrange(1000)}"
    if m := re.fullmatch(r"sequence<(\w+)(?:, \d+)?>", ros_type):
        return [_field_value(field, m.group(1), rng) for _ in range(3)]
    if m := re.fullmatch(r"([\w/]+)\[(\d+)\]", ros_type):  # a fixed-size array (6-DOF vectors)
        return [_field_value(field, m.group(1), rng) for _ in range(int(m.group(2)))]
    if "/" in ros_type:
        package, name = ros_type.split("/")
        nested = getattr(importlib.import_module(f"{package}.msg"), name)()
        _fill(nested, rng)
        return nested
    raise TypeError(f"field {field!r}: no test value for rosidl type {ros_type!r}")


def _fill(msg: Any, rng: random.Random) -> None:
    for field, ros_type in msg.get_fields_and_field_types().items():
        if (field, ros_type) == ("nanosec", "uint32"):
            value: Any = rng.randrange(1, 10**9)  # a valid builtin_interfaces/Time
        else:
            value = _field_value(field, ros_type, rng)
        setattr(msg, field, value)


def _float_fields(msg: Any) -> list[str]:
    """The float fields, scalars and fixed-size arrays (a 6-DOF message's vectors)."""
    kinds = re.compile(r"(double|float)(\[\d+\])?")
    return [f for f, t in msg.get_fields_and_field_types().items() if kinds.fullmatch(t)]


def _plain(value: Any) -> Any:
    """A field's value comparable with ==: a fixed-size array (numpy) as a list."""
    return value.tolist() if hasattr(value, "tolist") else value


def _round_trip(make_node: Any, spin_until: Any, msg: Any) -> Any:
    """Publish msg on a fresh topic until a subscription in the same context gets it."""
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    topic = f"/msbs_test/{type(msg).__name__.lower()}_{uuid.uuid4().hex[:12]}"
    received: list[Any] = []
    sub_node = make_node(f"sub_{uuid.uuid4().hex[:8]}")
    sub_node.create_subscription(type(msg), topic, received.append, qos)
    pub_node = make_node(f"pub_{uuid.uuid4().hex[:8]}")
    publisher = pub_node.create_publisher(type(msg), topic, qos)

    def got_one() -> bool:
        if not received:
            publisher.publish(msg)
        return bool(received)

    assert spin_until(got_one, timeout_sec=15.0), f"no {type(msg).__name__} arrived on {topic}"
    return received[0]


@pytest.mark.parametrize("name", MESSAGE_NAMES)
def test_message_round_trips_through_rclpy(name: str, make_node: Any, spin_until: Any) -> None:
    msg_type = getattr(importlib.import_module("msbs_interfaces.msg"), name)
    sent = msg_type()
    _fill(sent, random.Random(name))
    assert sent != msg_type(), "the filled message must differ from the default one"

    got = _round_trip(make_node, spin_until, sent)

    assert type(got) is msg_type
    for field in sent.get_fields_and_field_types():
        assert _plain(getattr(got, field)) == _plain(getattr(sent, field)), (
            f"{name}.{field} changed"
        )
    assert got == sent


# The messages that carry measurements or commands (floats). SafetyState carries none, and
# LoopTrace carries other messages as serialized bytes (their floats are tested as theirs).
FLOAT_MESSAGE_NAMES = [n for n in MESSAGE_NAMES if n not in ("SafetyState", "LoopTrace")]


@pytest.mark.parametrize("name", FLOAT_MESSAGE_NAMES)
def test_non_finite_floats_survive_the_wire(name: str, make_node: Any, spin_until: Any) -> None:
    # Invalid samples carry NaN (see the .msg comments): it must reach subscribers as NaN.
    msg_type = getattr(importlib.import_module("msbs_interfaces.msg"), name)
    sent = msg_type()
    specials = [math.nan, math.inf, -math.inf]
    fields = _float_fields(sent)
    assert fields, f"{name} has no float fields"
    for i, field in enumerate(fields):
        size = len(getattr(sent, field)) if hasattr(getattr(sent, field), "tolist") else 0
        setattr(sent, field, [specials[i % 3]] * size if size else specials[i % 3])

    got = _round_trip(make_node, spin_until, sent)

    for i, field in enumerate(fields):
        plain = _plain(getattr(got, field))
        for value in plain if isinstance(plain, list) else [plain]:
            if i % 3 == 0:
                assert math.isnan(value), f"{name}.{field}: NaN arrived as {value}"
            else:
                assert value == specials[i % 3], f"{name}.{field}: {specials[i % 3]} became {value}"


# --- setup tooling ---------------------------------------------------------------


def test_repair_cmake_rewrites_build_machine_paths_once(tmp_path: Path) -> None:
    repair_cmake = _load_script("repair_cmake")
    py_inc, np_inc = repair_cmake.local_includes()
    cmake = tmp_path / "share/std_msgs/cmake/export_std_msgs__rosidl_generator_pyExport.cmake"
    cmake.parent.mkdir(parents=True)
    original = (
        'INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
        "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include;"
        '${_IMPORT_PREFIX}/include/std_msgs"\n'
    )
    cmake.write_text(original)
    other = tmp_path / "share/std_msgs/package.xml"
    other.write_text("<path>/opt/python/cp311-cp311/include/python3.11</path>")

    assert repair_cmake.repair(tmp_path / "share") == [cmake]
    assert cmake.read_text() == (
        f'INTERFACE_INCLUDE_DIRECTORIES "{py_inc};{np_inc};${{_IMPORT_PREFIX}}/include/std_msgs"\n'
    )
    assert other.read_text().startswith("<path>/opt/python/"), "only *.cmake files are touched"
    assert repair_cmake.repair(tmp_path / "share") == [], "a second run must change nothing"


def test_venv_cmake_files_name_no_build_machine_paths() -> None:
    leftovers = [
        p for p in (Path(sys.prefix) / "share").rglob("*.cmake") if "/opt/python/" in p.read_text()
    ]
    assert not leftovers, f"unrepaired CMake files: {leftovers[:3]}"


def test_src_digest_ignores_module_edits_but_not_build_inputs(tmp_path: Path) -> None:
    src_digest = _load_script("src_digest")
    pkg = tmp_path / "msbs_demo"
    (pkg / "msbs_demo").mkdir(parents=True)
    (pkg / "launch").mkdir()
    module = pkg / "msbs_demo" / "core.py"
    module.write_text("X = 1\n")
    (pkg / "setup.py").write_text("setup()\n")
    (pkg / "launch" / "demo.launch.py").write_text("A = 1\n")
    (pkg / "msbs_demo" / "__pycache__").mkdir()
    base = src_digest.digest(tmp_path)

    module.write_text("X = 2\n")  # reached through the develop link: no rebuild
    (pkg / "msbs_demo" / "__pycache__" / "core.cpython-311.pyc").write_bytes(b"\0")
    assert src_digest.digest(tmp_path) == base

    changes = [
        lambda: (pkg / "setup.py").write_text("setup(name='x')\n"),
        lambda: (pkg / "launch" / "demo.launch.py").write_text("A = 2\n"),
        lambda: (pkg / "msbs_demo" / "new_module.py").write_text(""),
        lambda: (pkg / "package.xml").write_text("<package/>"),
    ]
    seen = {base}
    for change in changes:
        change()
        now = src_digest.digest(tmp_path)
        assert now not in seen
        seen.add(now)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        src_digest.digest(tmp_path / "nope")


def test_setup_names_missing_tools_before_doing_anything(tmp_path: Path) -> None:
    # A copy of the script in an empty tree, so a broken check cannot touch this workspace.
    (tmp_path / "scripts").mkdir()
    shutil.copy(WORKSPACE / "scripts" / "setup.sh", tmp_path / "scripts" / "setup.sh")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    python = Path(sys._base_executable if hasattr(sys, "_base_executable") else sys.executable)
    (bin_dir / "python3").symlink_to(python)
    for tool in (
        "bash",
        "env",
        "sed",
        "sort",
        "mktemp",
        "rm",
        "cat",
        "sha256sum",
        "cut",
        "dirname",
        "printf",
    ):
        found = shutil.which(tool)
        if found:
            (bin_dir / tool).symlink_to(found)
    env = {"PATH": str(bin_dir), "HOME": str(tmp_path), "CC": "no-such-cc"}
    result = subprocess.run(
        ["bash", str(tmp_path / "scripts" / "setup.sh")],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 1, result.stdout + result.stderr
    assert "cmake >= 3.16 (not found on PATH" in result.stderr
    assert "make (not found on PATH" in result.stderr
    assert "a C compiler (no-such-cc not found" in result.stderr
    assert "a C++ compiler" in result.stderr
    assert "CMake Error" not in result.stderr
    assert not (tmp_path / ".venv").exists(), "setup must stop before creating the venv"
