"""msbs_graph.middleware: the Fast DDS profile every msbs process loads."""

from __future__ import annotations

import os
import subprocess
import sys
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
    assert names == ["other", "msbs_default"]  # the user's own profile is kept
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


def _transport_setup(path: str) -> tuple[list[str | None], list[str | None], str | None]:
    """(the default participant's user transport ids, its initial peers' addresses, its
    useBuiltinTransports) of the profile file `path`."""
    root = ET.parse(path).getroot()
    participant = next(
        p for p in root.iter(f"{{{NS['f']}}}participant") if p.get("is_default_profile") == "true"
    )
    ids = [t.text for t in participant.iterfind("f:rtps/f:userTransports/f:transport_id", NS)]
    peers = [
        a.text
        for a in participant.iterfind(
            "f:rtps/f:builtin/f:initialPeersList/f:locator/f:udpv4/f:address", NS
        )
    ]
    builtin = participant.find("f:rtps/f:useBuiltinTransports", NS)
    return ids, peers, None if builtin is None else builtin.text


def test_the_coils_process_profile_has_udp_on_the_loopback_only(tmp_path: Path) -> None:
    copy = middleware.profile_without_shared_memory(middleware.PROFILE, tmp_path)
    assert copy.parent == tmp_path
    assert _transport_setup(str(copy)) == (
        [middleware.LOOPBACK_TRANSPORT],
        ["127.0.0.1"],
        "false",
    )
    root = ET.parse(copy).getroot()
    # The descriptor comes first: Fast DDS looks a transport up as it reads its user
    # (placed after, the whole profile was refused and the process kept shared memory).
    assert root[0].tag == f"{{{NS['f']}}}transport_descriptors"
    descriptor = root[0][0]
    assert descriptor.findtext("f:type", namespaces=NS) == "UDPv4"
    assert descriptor.findtext("f:maxInitialPeersRange", namespaces=NS) == str(
        middleware.LOCALHOST_PEER_IDS
    )
    assert descriptor.findtext("f:interfaceWhiteList/f:address", namespaces=NS) == "127.0.0.1"
    # Unicast discovery only (no multicast locator made), msbs's timings kept.
    builtin = root.find("f:participant/f:rtps/f:builtin", NS)
    assert builtin is not None
    assert builtin.find("f:metatrafficUnicastLocatorList/f:locator", NS) is not None
    assert builtin.find("f:metatrafficMulticastLocatorList", NS) is None
    assert _seconds(builtin.find("f:discovery_config/f:leaseAnnouncement", NS)) == 0.5
    # A copy of a copy is the copy: a respawned coils' process edits its id's copy once.
    assert middleware.profile_without_shared_memory(copy, tmp_path) == copy
    respawned = middleware.profile_with_participant_id(16, copy, tmp_path)
    assert _participant_id(str(respawned)) == "16"
    assert _transport_setup(str(respawned))[0] == [middleware.LOOPBACK_TRANSPORT]


def test_the_coils_process_leaves_its_shared_memory_only_by_the_discovery_range(
    tmp_path: Path,
) -> None:
    # LOCALHOST, as msbs run sets it: the copy, and SYSTEM_DEFAULT so that rmw_fastrtps
    # takes the copy's transports (under LOCALHOST it adds its own shared memory).
    env = {middleware.RANGE_ENV: "LOCALHOST"}
    assert middleware.without_shared_memory(env, tmp_path) is None
    assert env[middleware.RANGE_ENV] == "SYSTEM_DEFAULT"
    assert Path(env[middleware.PROFILE_ENV]).parent == tmp_path
    assert _transport_setup(env[middleware.PROFILE_ENV])[0] == [middleware.LOOPBACK_TRANSPORT]
    # SUBNET or unset: Fast DDS's own transports, UDP only.
    for scope in ("SUBNET", "SYSTEM_DEFAULT", ""):
        env = {middleware.RANGE_ENV: scope} if scope else {}
        assert middleware.without_shared_memory(env, tmp_path) is None
        assert env[middleware.BUILTIN_TRANSPORTS_ENV] == "UDPv4"
        assert env.get(middleware.RANGE_ENV, "") == scope
        assert env[middleware.PROFILE_ENV] == str(middleware.PROFILE)
    off = {middleware.RANGE_ENV: "OFF"}
    assert middleware.without_shared_memory(off, tmp_path) is None
    assert off == {middleware.RANGE_ENV: "OFF", middleware.PROFILE_ENV: str(middleware.PROFILE)}


def test_the_coils_process_says_why_it_keeps_shared_memory(tmp_path: Path) -> None:
    other = {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}
    assert "is not Fast DDS" in str(middleware.without_shared_memory(other, tmp_path))
    peers = {middleware.RANGE_ENV: "LOCALHOST", "ROS_STATIC_PEERS": "10.0.0.2;no.such.host."}
    why = middleware.without_shared_memory(peers, tmp_path)
    assert why is not None and "'no.such.host.' does not resolve" in why, why
    assert peers[middleware.RANGE_ENV] == "LOCALHOST"
    chosen = {middleware.RANGE_ENV: "SUBNET", middleware.BUILTIN_TRANSPORTS_ENV: "SHM"}
    assert "FASTDDS_BUILTIN_TRANSPORTS=SHM" in str(middleware.without_shared_memory(chosen))
    assert chosen[middleware.BUILTIN_TRANSPORTS_ENV] == "SHM"
    # A user's profile that sets transports of its own is left as it is, and said so.
    mine = tmp_path / "mine.xml"
    mine.write_text(
        '<?xml version="1.0"?><profiles xmlns="' + NS["f"] + '">'
        '<participant profile_name="p" is_default_profile="true"><rtps>'
        "<userTransports><transport_id>t</transport_id></userTransports>"
        "</rtps></participant></profiles>"
    )
    env = {middleware.RANGE_ENV: "LOCALHOST", middleware.PROFILE_ENV: str(mine)}
    why = middleware.without_shared_memory(env, tmp_path)
    assert why is not None and "mine.xml" in why and "<userTransports>" in why
    assert env == {middleware.RANGE_ENV: "LOCALHOST", middleware.PROFILE_ENV: str(mine)}
    bad = tmp_path / "bad.xml"
    bad.write_text("<profiles>")
    env = {middleware.RANGE_ENV: "LOCALHOST", middleware.PROFILE_ENV: str(bad)}
    assert "cannot be read" in str(middleware.without_shared_memory(env, tmp_path))


_MAPS_PROBE = """
import sys
from msbs_graph import middleware
kept = middleware.without_shared_memory() if sys.argv[1] == "loop" else None
import rclpy
from std_msgs.msg import Float64
rclpy.init()
node = rclpy.create_node("maps_probe")
node.create_publisher(Float64, "/maps_probe", 10)
node.create_subscription(Float64, "/maps_probe", lambda m: None, 10)
print(kept, middleware.maps_shared_memory())
"""


# A user's profile whose <transport_descriptors> come after its default participant
# (valid for Fast DDS: that participant uses none of them).
_DESCRIPTORS_AFTER = (
    '<?xml version="1.0"?><profiles xmlns="' + NS["f"] + '">'
    '<participant profile_name="p" is_default_profile="true"><rtps><name>x</name></rtps>'
    "</participant><transport_descriptors><transport_descriptor>"
    "<transport_id>other</transport_id><type>UDPv4</type>"
    "</transport_descriptor></transport_descriptors></profiles>"
)


@pytest.mark.parametrize(
    "scope", ["LOCALHOST", "SUBNET", "", "ROS_LOCALHOST_ONLY", "LOCALHOST, descriptors after"]
)
def test_a_loop_process_maps_no_shared_memory_under_any_range(
    scope: str, tmp_path: Path, ros_domain_id: int
) -> None:
    # Fast DDS itself, judged from outside the environment variables: a participant with
    # a shared-memory transport maps its own segment (/dev/shm/fastrtps_<id>) as it starts.
    drop = (middleware.RANGE_ENV, middleware.PROFILE_ENV, middleware.BUILTIN_TRANSPORTS_ENV)
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env.pop(middleware.LOCALHOST_ONLY_ENV, None)
    env.update(ROS_DOMAIN_ID=str(ros_domain_id), TMPDIR=str(tmp_path))  # copies go there
    if scope == "ROS_LOCALHOST_ONLY":  # rcl (jazzy) still takes it as LOCALHOST
        env[middleware.LOCALHOST_ONLY_ENV] = "1"
    elif scope.startswith("LOCALHOST, "):
        mine = tmp_path / "mine.xml"
        mine.write_text(_DESCRIPTORS_AFTER)
        env.update({middleware.RANGE_ENV: "LOCALHOST", middleware.PROFILE_ENV: str(mine)})
    elif scope:
        env[middleware.RANGE_ENV] = scope
    seen = {}
    for role in ("loop", "other"):
        out = subprocess.run(
            [sys.executable, "-c", _MAPS_PROBE, role],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        ).stdout.split()
        seen[role] = (out[0], out[1])
    assert seen["loop"] == ("None", "False"), seen  # done, and no segment mapped
    assert seen["other"][1] == "True", seen  # the same process without it maps its segment
    assert middleware.maps_shared_memory(os.getpid()) is not None  # /proc can tell here


def test_the_setup_is_refused_where_a_profile_sets_its_own_transports(tmp_path: Path) -> None:
    # Under SUBNET too: FASTDDS_BUILTIN_TRANSPORTS does nothing for a profile whose default
    # participant chose its transports (or asked for the built-in ones itself).
    for rtps in (
        "<useBuiltinTransports>true</useBuiltinTransports>",
        "<userTransports><transport_id>t</transport_id></userTransports>",
        "<defaultUnicastLocatorList><locator/></defaultUnicastLocatorList>",
        "<builtin><metatrafficMulticastLocatorList><locator/></metatrafficMulticastLocatorList>"
        "</builtin>",
    ):
        mine = tmp_path / "mine.xml"
        mine.write_text(
            '<?xml version="1.0"?><profiles xmlns="' + NS["f"] + '">'
            f'<participant profile_name="p" is_default_profile="true"><rtps>{rtps}</rtps>'
            "</participant></profiles>"
        )
        tag = rtps.split(">", 1)[0].lstrip("<")
        if tag == "builtin":
            tag = "metatrafficMulticastLocatorList"
        for scope in ("SUBNET", "LOCALHOST"):
            env = {middleware.RANGE_ENV: scope, middleware.PROFILE_ENV: str(mine)}
            why = middleware.without_shared_memory(env, tmp_path)
            assert why is not None and f"<{tag}>" in why and "mine.xml" in why, (scope, why)
            assert middleware.BUILTIN_TRANSPORTS_ENV not in env
            assert env[middleware.RANGE_ENV] == scope


def test_the_copy_is_put_at_the_front_and_localhost_only_is_localhost(tmp_path: Path) -> None:
    mine = tmp_path / "mine.xml"
    mine.write_text(_DESCRIPTORS_AFTER)
    copy = middleware.profile_without_shared_memory(mine, tmp_path)
    root = ET.parse(copy).getroot()
    ids = [
        e.findtext("f:transport_id", namespaces=NS)
        for e in root.iter(f"{{{NS['f']}}}transport_descriptor")
    ]
    assert root[0].tag == f"{{{NS['f']}}}transport_descriptors"
    assert ids == [middleware.LOOPBACK_TRANSPORT, "other"]  # ours first, the user's kept
    env = {middleware.LOCALHOST_ONLY_ENV: "1", middleware.RANGE_ENV: "SUBNET"}
    assert middleware.without_shared_memory(env, tmp_path) is None
    assert env[middleware.RANGE_ENV] == "SYSTEM_DEFAULT"
    assert middleware.LOCALHOST_ONLY_ENV not in env  # or rcl would make it LOCALHOST again


def test_a_profile_folder_others_may_write_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The copies' default folder is a fixed name under the temporary directory: another
    # user could make it first and put a profile of theirs where Fast DDS reads it.
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))
    folder = tmp_path / f"msbs-fastdds-{os.getuid()}"
    folder.mkdir(mode=0o777)
    folder.chmod(0o777)
    with pytest.raises(ValueError, match="writable by no other"):
        middleware.profile_without_shared_memory(middleware.PROFILE)
    env = {middleware.RANGE_ENV: "LOCALHOST"}
    assert "writable by no other" in str(middleware.without_shared_memory(env))
    assert env == {
        middleware.RANGE_ENV: "LOCALHOST",
        middleware.PROFILE_ENV: str(middleware.PROFILE),
    }
    folder.chmod(0o700)
    assert middleware.profile_without_shared_memory(middleware.PROFILE).parent == folder


def test_static_peers_are_carried_into_the_copy(tmp_path: Path) -> None:
    # Under LOCALHOST, rmw_fastrtps announces to ROS_STATIC_PEERS (other hosts) as well as
    # to 127.0.0.1, on every interface: the copy does the same, without shared memory.
    env = {middleware.RANGE_ENV: "LOCALHOST", "ROS_STATIC_PEERS": " 169.254.211.2 ; localhost"}
    assert middleware.without_shared_memory(env, tmp_path) is None
    assert env[middleware.RANGE_ENV] == "SYSTEM_DEFAULT"
    copy = env[middleware.PROFILE_ENV]
    assert _transport_setup(copy) == (
        [middleware.PEERS_TRANSPORT],
        ["169.254.211.2", "127.0.0.1", "127.0.0.1"],
        "false",
    )
    root = ET.parse(copy).getroot()
    assert (
        root.find("f:transport_descriptors/f:transport_descriptor/f:interfaceWhiteList", NS) is None
    )
    assert middleware.static_peers("") == ()
    # Different peers, a different copy; the loopback-only copy is not reused for them.
    loopback = middleware.profile_without_shared_memory(middleware.PROFILE, tmp_path)
    assert Path(copy) != loopback
    assert _transport_setup(str(loopback))[0] == [middleware.LOOPBACK_TRANSPORT]
