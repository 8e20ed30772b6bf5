"""The rig link's configs from the ParamSpecs (msbs_rig.params): LinkConfig and
EmulatorConfig take their defaults from the specs, refuse a value out of a spec's range
with the error naming the parameter, its value and the range, and share their specs
with the bridge node and the plant (one range per tunable)."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from msbs.params import PLANT_PARAMS, ParamError, ParamSpec
from msbs.runtime.coil_guard import GUARD_PARAMS
from msbs.settings import PLANT_SIDE_TABLE
from msbs_rig import emulator
from msbs_rig.bridge_node import BridgeNode
from msbs_rig.emulator import EmulatorConfig, RigEmulator
from msbs_rig.link import AUTO_TIMEOUT_LOCKSTEP, LinkConfig
from msbs_rig.params import BRIDGE_PARAMS, EMULATOR_PARAMS

LINK_TABLES = (BRIDGE_PARAMS, PLANT_PARAMS)
EMULATOR_TABLES = (EMULATOR_PARAMS, GUARD_PARAMS)


def specced(cls: type, tables: tuple) -> list[ParamSpec]:
    """The spec of each field of `cls` that a table of `tables` defines."""
    out = []
    for f in dataclasses.fields(cls):
        for t in tables:
            if f.name in t:
                out.append(t[f.name])
                break
    return out


def outside(s: ParamSpec) -> list[object]:
    """Values the spec refuses: past either end of its range, or not one of its choices."""
    if s.choices:
        return ["warp"]
    bad: list[object] = [math.nan]
    if s.lo is not None:
        bad.append(s.lo - max(1.0, abs(s.lo)))
    if s.hi is not None:
        bad.append(s.hi * 2 + 1)
    return bad


def test_every_tunable_field_is_a_spec_with_its_default() -> None:
    link = specced(LinkConfig, LINK_TABLES)
    assert {s.name for s in link} == {f.name for f in dataclasses.fields(LinkConfig)} - {"lockstep"}
    cfg = LinkConfig()
    for s in link:
        if s.name != "sample_timeout":  # 0 = auto, resolved (below)
            assert getattr(cfg, s.name) == s.default_for("paper-sim"), s.name
    not_specced = {"preset", "scenario", "overrides", "faults", "nonce", "key", "key_file"}
    emu = specced(EmulatorConfig, EMULATOR_TABLES)
    assert {s.name for s in emu} == {f.name for f in dataclasses.fields(EmulatorConfig)} - (
        not_specced
    )
    e = EmulatorConfig()
    for s in emu:
        assert getattr(e, s.name) == s.default_for("paper-sim"), s.name


def test_the_configs_share_their_specs_with_the_node_and_the_plant() -> None:
    node = BridgeNode.TABLE
    for s in specced(LinkConfig, LINK_TABLES):
        assert node[s.name] is s, s.name  # the bridge declares the very spec LinkConfig checks
    assert EMULATOR_PARAMS["hello_interval"] is BRIDGE_PARAMS["hello_interval"]
    assert emulator.TABLE is PLANT_SIDE_TABLE
    # u_max: the plant's one range, the chopper's 110 V supply (docs/bridge.md, "u_max").
    assert (PLANT_PARAMS["u_max"].lo, PLANT_PARAMS["u_max"].hi) == (1.0, 110.0)


@pytest.mark.parametrize("s", specced(LinkConfig, LINK_TABLES), ids=lambda s: s.name)
def test_link_config_refuses_out_of_range_naming_the_parameter(s: ParamSpec) -> None:
    for value in outside(s):
        with pytest.raises(ParamError, match=rf"^{s.name}=.* allowed {re.escape(s.range_text())}$"):
            LinkConfig(**{s.name: value})


@pytest.mark.parametrize("s", specced(EmulatorConfig, EMULATOR_TABLES), ids=lambda s: s.name)
def test_emulator_config_refuses_out_of_range_naming_the_parameter(s: ParamSpec) -> None:
    for value in outside(s):
        with pytest.raises(ParamError, match=rf"^{s.name}=.* allowed {re.escape(s.range_text())}$"):
            EmulatorConfig(**{s.name: value}).check()


def test_the_old_ranges_are_gone() -> None:
    """The link took u_max up to 1000 V and the HELLO period down to 0: one range now."""
    with pytest.raises(ParamError, match=r"u_max=1000 is out of range: allowed \[1, 110\] V"):
        LinkConfig(u_max=1000)
    for make in (
        lambda: LinkConfig(hello_interval=0.005),
        EmulatorConfig(hello_interval=0.005).check,
    ):
        with pytest.raises(ParamError, match=r"hello_interval=0.005 .* allowed \[0.01, 60\] s"):
            make()
    with pytest.raises(ParamError, match="bind_address='nowhere..' is not valid"):
        LinkConfig(bind_address="nowhere..")
    with pytest.raises(ValueError, match="host_gone=0 is out of range"):
        RigEmulator(EmulatorConfig(host_gone=0, port=0))


def test_link_config_from_a_nodes_values() -> None:
    values = {**BridgeNode.TABLE.defaults("rig"), "u_max": 60, "max_batch": 9, "extra": 1}
    cfg = LinkConfig.from_values(values, lockstep=True)
    assert (cfg.u_max, cfg.max_batch, cfg.rig_port) == (60.0, 9, BRIDGE_PARAMS["rig_port"].default)
    assert isinstance(cfg.u_max, float)  # as its spec's type
    assert cfg.sample_timeout == AUTO_TIMEOUT_LOCKSTEP  # 0 = auto, lockstep
    realtime = LinkConfig.from_values({**values, "control_period": 0.001})
    assert realtime.sample_timeout == 0.002  # 2 control periods
    assert LinkConfig.from_values({**values, "sample_timeout": 0.2}).sample_timeout == 0.2
    with pytest.raises(ParamError, match=r"max_batch=0 is out of range: allowed \[1, 100000\]"):
        LinkConfig.from_values({**values, "max_batch": 0})
