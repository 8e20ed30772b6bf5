"""msbs_graph.middleware: the Fast DDS profile every msbs process loads."""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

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


def _participant_id(path: str) -> str | None:
    root = ET.parse(path).getroot()
    for p in root.iter(f"{{{NS['f']}}}participant"):
        if p.get("is_default_profile") == "true":
            pid = p.find("f:rtps/f:participantID", NS)
            return None if pid is None else pid.text
    return None


def test_restarted_processes_get_fresh_participant_ids_that_localhost_discovery_reaches() -> None:
    ids = [middleware.respawn_participant_id(n) for n in range(1, 40)]
    given = [i for i in ids if i is not None]
    assert given == list(range(middleware.FIRST_RESPAWN_ID, middleware.LOCALHOST_PEER_IDS))
    assert len(set(given)) == len(given)  # never the same id twice in a run
    assert ids[len(given) :] == [None] * (len(ids) - len(given))
    assert middleware.respawn_participant_id(0) is None


def test_the_respawn_profile_is_the_profile_in_effect_with_only_the_id_added(
    tmp_path: Path,
) -> None:
    env = middleware.respawn_environment(3, {}, tmp_path)
    assert env is not None
    copy = env[middleware.PROFILE_ENV]
    assert Path(copy).parent == tmp_path
    assert _participant_id(copy) == str(middleware.FIRST_RESPAWN_ID + 2)
    root = ET.parse(copy).getroot()
    participant = root.find("f:participant", NS)
    assert participant is not None
    announce = participant.find("f:rtps/f:builtin/f:discovery_config/f:leaseAnnouncement", NS)
    assert _seconds(announce) == 0.5  # msbs's timings kept
    writer = root.find("f:data_writer", NS)
    assert writer is not None
    assert _seconds(writer.find("f:times/f:heartbeatPeriod", NS)) == 0.1
    # The original is untouched: the processes not restarted keep Fast DDS's own choice.
    assert _participant_id(str(middleware.PROFILE)) is None


def test_the_respawn_profile_derives_from_the_users_profile(tmp_path: Path) -> None:
    mine = tmp_path / "mine.xml"
    mine.write_text(
        '<?xml version="1.0"?><dds><profiles xmlns="' + NS["f"] + '">'
        '<participant profile_name="other"><rtps><name>x</name></rtps></participant>'
        "</profiles></dds>"
    )
    env = middleware.respawn_environment(1, {middleware.PROFILE_ENV: str(mine)}, tmp_path)
    assert env is not None
    copy = env[middleware.PROFILE_ENV]
    assert _participant_id(copy) == str(middleware.FIRST_RESPAWN_ID)
    root = ET.parse(copy).getroot()
    names = [p.get("profile_name") for p in root.iter(f"{{{NS['f']}}}participant")]
    assert names == ["other", "msbs_respawned"]  # the user's own profile is kept
    assert "<participantID>" not in mine.read_text()


def test_a_respawn_profile_from_a_bad_file_or_id_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text("<profiles>")
    with pytest.raises(ValueError, match="bad.xml: cannot be read"):
        middleware.profile_with_participant_id(16, bad, tmp_path)
    with pytest.raises(ValueError, match="missing.xml: cannot be read"):
        middleware.profile_with_participant_id(16, tmp_path / "missing.xml", tmp_path)
    other = tmp_path / "other.xml"
    other.write_text("<dds><log/></dds>")
    with pytest.raises(ValueError, match="other.xml: no <profiles>"):
        middleware.profile_with_participant_id(16, other, tmp_path)
    with pytest.raises(ValueError, match="participant id 120: must be 0-119"):
        middleware.profile_with_participant_id(120, middleware.PROFILE, tmp_path)


def test_no_respawn_profile_for_another_rmw(tmp_path: Path) -> None:
    env = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert middleware.respawn_environment(1, env, tmp_path) is None
    assert list(tmp_path.iterdir()) == []
