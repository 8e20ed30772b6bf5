"""msbs_graph.middleware: the Fast DDS profile every msbs process loads."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET

import pytest

from msbs_graph import middleware

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def _seconds(element: ET.Element | None) -> float:
    assert element is not None
    sec = element.find("f:sec", NS)
    nsec = element.find("f:nanosec", NS)
    assert sec is not None and nsec is not None
    return int(sec.text or "0") + int(nsec.text or "0") * 1e-9


def test_the_profile_sets_only_the_two_periods_as_defaults() -> None:
    root = ET.parse(middleware.PROFILE).getroot()
    participant = root.find("f:participant", NS)
    writer = root.find("f:data_writer", NS)
    assert participant is not None and participant.get("is_default_profile") == "true"
    assert writer is not None and writer.get("is_default_profile") == "true"
    announce = participant.find("f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement", NS)
    assert _seconds(announce) == 0.5
    assert _seconds(writer.find("f:times/f:heartbeatPeriod", NS)) == 0.1
    # Nothing else: rmw_fastrtps keeps its transports, QoS and discovery range.
    assert [e.tag.split("}")[1] for e in participant.iter()] == [
        "participant",
        "rtps",
        "builtin",
        "discovery_config",
        "leaseAnnouncement",
        "sec",
        "nanosec",
    ]
    assert len(list(root)) == 2


def test_use_profile_points_fast_dds_at_it_when_unset_or_empty() -> None:
    for env in ({}, {middleware.PROFILE_ENV: ""}, {"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}):
        assert middleware.use_profile(env) == str(middleware.PROFILE)
        assert env[middleware.PROFILE_ENV] == str(middleware.PROFILE)


def test_use_profile_leaves_the_users_profile_and_other_rmws_alone() -> None:
    mine = {middleware.PROFILE_ENV: "/etc/my_fastdds.xml"}
    assert middleware.use_profile(mine) == "/etc/my_fastdds.xml"
    assert mine == {middleware.PROFILE_ENV: "/etc/my_fastdds.xml"}
    cyclone = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert middleware.use_profile(cyclone) is None
    assert cyclone == {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}


def test_use_profile_sets_this_processs_environment_for_the_processes_it_starts(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(middleware.PROFILE_ENV, raising=False)
    monkeypatch.delenv("RMW_IMPLEMENTATION", raising=False)
    assert middleware.use_profile() == str(middleware.PROFILE)
    assert os.environ[middleware.PROFILE_ENV] == str(middleware.PROFILE)
