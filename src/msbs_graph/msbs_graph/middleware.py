"""The middleware profile every msbs process loads: Fast DDS timings for a loop on one host.

Two Fast DDS 2.14 defaults cost every run seconds (measured on this project's 2-vCPU
machine, quiet, a 1 s lockstep `msbs run` with a bag; BENCHMARKS.md, "Start-up and
shutdown"):

- A participant announces itself every 3 s once its first five announcements (0.5 s)
  are out. The runner starts before its nodes, so its first announcements find nobody,
  and a node that missed them was found up to 3 s later: the plant's start gate, which
  waits for the runner's monitor, opened 4.0-4.2 s into the run instead of 2.2-2.5 s.
- A reliable writer sends a heartbeat every 3 s, and a reader acknowledges on a heartbeat.
  A node's close waits for its readers' acknowledgements (LoopNode.close), so every
  shutdown took 1.5-4 s; with a 0.1 s heartbeat it takes 0.2-0.4 s. A lost sample is
  also asked for again after at most 0.1 s instead of 3 s.

`fastdds_profile.xml` changes only these two periods: rmw_fastrtps still applies the
ROS QoS of every endpoint, its transports and the discovery range over it. A profile of
the user's own (FASTRTPS_DEFAULT_PROFILES_FILE set) is left alone, and so is any other
RMW implementation.

**A process started again** (`msbs run --respawn`) gets a Fast DDS participant id that no
process of the run has had (`respawn_environment`). Fast DDS picks the lowest free id by
itself, so a process restarted after a SIGKILL took the dead one's id, and with it the
dead one's shared-memory port (/dev/shm/fastrtps_port<N>), which Fast DDS 2.14 reopens as
a "zombie". The other processes' writers can keep the old port cached, and then the new
reader matches every topic and receives nothing: a full `make test` (2026-12-23) saw a
restarted estimator get no input through four restarts in 110 s while the plant resent
its step 216 times (eProsima/Fast-DDS issues 5053, 5469 and 2811, pull request 4728). A
port number never opened before in the run has no cached state anywhere. The ids start at
FIRST_RESPAWN_ID, above any graph's processes, and stay below LOCALHOST_PEER_IDS: with
discovery LOCALHOST rmw_fastrtps announces a participant to ids 0-31 only
(`maxInitialPeersRange` 32), so two restarted processes must both lie there to find each
other. A run that has used them all starts further processes with Fast DDS's own choice.

**Shared memory.** The loop nodes' processes (every process spin_nodes runs with a
LoopNode: plant_sim, the hardware bridges, the sensors, estimators, controllers and the
balance) have no Fast DDS shared-memory transport (`without_shared_memory`); they reach
every participant over UDP on the loopback interface. Fast DDS 2.14's shared-memory port
is a queue in shared memory behind an interprocess mutex that the writer and the reading
process both take. A reading process that is stopped (SIGSTOP, a debugger, Ctrl-Z on an
operator's `ros2 topic echo`) while its listener holds that mutex blocks every writer to
it for as long as it stays stopped, and the port watchdog that would declare it dead waits
on the same mutex. Measured here (2 vCPUs, 2026-12-24; bench/bench_frozen_reader.py): a
2 kHz publisher to a reader stopped 50 times for 0.3 s had a publish() block for the whole
stop, 301 ms, in 1 and in 2 of the 50; the same publisher without shared memory never
blocked (longest 33 ms, host noise), the stopped reader only losing what overflowed its
socket. A plant blocked in publish() steps no physics and trips no watchdog; a controller
blocked by a stopped balance sent nothing for 75 ms and the plant's watchdog landed the
model (tests/graph/test_realtime_faults.py, before the balance's and the controller's
processes left shared memory too). The recorder, the live view, the runner and the replay
player keep shared memory: Fast DDS uses it only where both ends have it, so every link
with a loop process at either end is UDP.
"""

from __future__ import annotations

import hashlib
import os
import socket
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, MutableMapping, Sequence
from pathlib import Path

__all__ = [
    "FIRST_RESPAWN_ID",
    "LOCALHOST_PEER_IDS",
    "PROFILE",
    "PROFILE_ENV",
    "maps_shared_memory",
    "profile_with_participant_id",
    "profile_without_shared_memory",
    "respawn_environment",
    "respawn_participant_id",
    "static_peers",
    "use_profile",
    "without_shared_memory",
]

PROFILE = Path(__file__).with_name("fastdds_profile.xml")
PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
# The RMW implementations that read Fast DDS profiles (no RMW_IMPLEMENTATION: Jazzy's
# default, rmw_fastrtps_cpp).
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")
# The first participant id of a process started again in a run: a run has at most a
# runner, a recorder and ten node processes (ids 0-11 by Fast DDS's lowest-free rule).
FIRST_RESPAWN_ID = 16
# rmw_fastrtps (jazzy) under ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: its UDP transport's
# maxInitialPeersRange, the participant ids a participant announces itself to.
LOCALHOST_PEER_IDS = 32
RANGE_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
LOCALHOST_ONLY_ENV = "ROS_LOCALHOST_ONLY"
BUILTIN_TRANSPORTS_ENV = "FASTDDS_BUILTIN_TRANSPORTS"
# The transport of a process kept off shared memory (without_shared_memory).
LOOPBACK_TRANSPORT = "msbs_udp_loopback"
PEERS_TRANSPORT = "msbs_udp_static_peers"  # ROS_STATIC_PEERS given: every interface
STATIC_PEERS_ENV = "ROS_STATIC_PEERS"
LOOPBACK = "127.0.0.1"


def use_profile(environ: MutableMapping[str, str] | None = None) -> str | None:
    """Point Fast DDS at msbs's profile unless another is set; call before rclpy.init.

    Sets PROFILE_ENV in `environ` (default: this process's environment, which the
    processes it starts inherit) when it is unset or empty and the RMW is Fast DDS.
    Returns the profile file in effect (the user's, or msbs's), or None for another RMW."""
    env = os.environ if environ is None else environ
    if env.get("RMW_IMPLEMENTATION", "") not in FASTDDS_RMWS:
        return None
    if not env.get(PROFILE_ENV):
        env[PROFILE_ENV] = str(PROFILE)
    return env[PROFILE_ENV]


def _default_participant(
    profile: Path,
) -> tuple[ET.ElementTree[ET.Element], str, ET.Element, ET.Element]:
    """(tree, namespace prefix, <profiles>, the default participant profile's <rtps>) of
    the Fast DDS profile file `profile`, the participant and <rtps> made if missing;
    ValueError naming the file if it cannot be read as a Fast DDS profile."""
    try:
        tree = ET.parse(profile)
    except (OSError, ET.ParseError) as exc:
        raise ValueError(f"Fast DDS profile {profile}: cannot be read ({exc})") from None
    root = tree.getroot()
    # <profiles> is the root or a child of <dds>, in the Fast DDS namespace or none.
    profiles = next((e for e in [root, *root] if e.tag.rsplit("}", 1)[-1] == "profiles"), None)
    if profiles is None:
        raise ValueError(f"Fast DDS profile {profile}: no <profiles> element")
    ns = profiles.tag[: profiles.tag.index("}") + 1] if profiles.tag.startswith("{") else ""
    participant = next(
        (
            p
            for p in profiles.findall(f"{ns}participant")
            if p.get("is_default_profile", "").lower() == "true"
        ),
        None,
    )
    if participant is None:
        participant = ET.SubElement(
            profiles,
            f"{ns}participant",
            {"profile_name": "msbs_default", "is_default_profile": "true"},
        )
    return tree, ns, profiles, _child(participant, f"{ns}rtps")


def _edited_copy(
    profile: Path,
    name: str,
    edit: Callable[[str, ET.Element, ET.Element], None],
    directory: Path | None = None,
) -> Path:
    """A copy of the Fast DDS profile file `profile` changed by `edit(ns, profiles, rtps)`
    (_default_participant's), written to `directory` (default: a folder of this user's
    alone under the temporary directory, refused if another user owns it or may write to
    it: Fast DDS would load what they put there) as `name`-<digest of the source's
    path>.xml, so concurrent runs share it; its path. ValueError naming the file if
    `profile` cannot be read as a Fast DDS profile, `edit` refuses it, or the copy cannot
    be written."""
    tree, ns, profiles, rtps = _default_participant(profile)
    try:
        edit(ns, profiles, rtps)
    except ValueError as exc:
        raise ValueError(f"Fast DDS profile {profile}: {exc}") from None
    if ns:  # written back as the default namespace, not as "ns0:" (Fast DDS reads names)
        ET.register_namespace("", ns[1:-1])
    folder = directory or Path(tempfile.gettempdir()) / f"msbs-fastdds-{os.getuid()}"
    digest = hashlib.sha256(str(profile.resolve()).encode()).hexdigest()[:8]
    out = folder / f"{name}-{digest}.xml"
    partial = out.with_suffix(f".{os.getpid()}.part")
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        if directory is None:
            st = folder.stat()
            if st.st_uid != os.getuid() or st.st_mode & 0o022:
                raise ValueError(
                    f"Fast DDS profile folder {folder}: owned by uid {st.st_uid} with mode "
                    f"{st.st_mode & 0o777:o}; it must be this user's and writable by no other"
                )
        tree.write(partial, encoding="UTF-8", xml_declaration=True)
        os.replace(partial, out)  # whole or not at all, for a run starting beside this one
    except OSError as exc:
        raise ValueError(f"Fast DDS profile {out}: cannot be written ({exc})") from None
    return out


def _child(parent: ET.Element, tag: str) -> ET.Element:
    """`parent`'s first `tag` child, added if it has none."""
    found = parent.find(tag)
    return found if found is not None else ET.SubElement(parent, tag)


def profile_with_participant_id(
    participant_id: int, profile: Path, directory: Path | None = None
) -> Path:
    """A copy of the Fast DDS profile file `profile` whose default participant profile
    (added if it has none) has `<rtps><participantID>` = `participant_id` (_edited_copy's
    folder, name and errors); its path."""
    if not 0 <= participant_id < 120:
        # Port 7400 + 250 x domain + 11 + 2 x id must stay inside the domain's block.
        raise ValueError(f"participant id {participant_id}: must be 0-119")

    def edit(ns: str, _profiles: ET.Element, rtps: ET.Element) -> None:
        _child(rtps, f"{ns}participantID").text = str(participant_id)

    return _edited_copy(profile, f"participant{participant_id}", edit, directory)


def profile_without_shared_memory(
    profile: Path, directory: Path | None = None, peers: Sequence[str] = ()
) -> Path:
    """A copy of the Fast DDS profile file `profile` whose default participant has one
    transport, UDPv4, and discovers as rmw_fastrtps does under LOCALHOST: unicast only,
    announced to 127.0.0.1 (and to the IPv4 addresses `peers`, ROS_STATIC_PEERS resolved)
    for participant ids below LOCALHOST_PEER_IDS; on the loopback interface only unless
    `peers` are given (the module docstring says why; _edited_copy's folder and errors).
    `profile` itself if it is such a copy already; ValueError if its default participant
    sets transports or discovery locators of its own (they would be overridden)."""
    transport = PEERS_TRANSPORT if peers else LOOPBACK_TRANSPORT

    def edit(ns: str, profiles: ET.Element, rtps: ET.Element) -> None:
        own = [t.text for t in rtps.iterfind(f"{ns}userTransports/{ns}transport_id")]
        if own == [transport]:
            raise _AlreadyDone
        refused = _own_transport_setup(ns, rtps)
        if refused is not None:
            raise ValueError(refused)
        builtin = _child(rtps, f"{ns}builtin")
        # A <transport_descriptors> of its own, first: Fast DDS looks a transport up as it
        # reads the participant that uses it, and drops the whole file if it is not there
        # yet (the process would then run on its built-in transports, shared memory too).
        descriptors = ET.Element(f"{ns}transport_descriptors")
        profiles.insert(0, descriptors)
        descriptor = ET.SubElement(descriptors, f"{ns}transport_descriptor")
        ET.SubElement(descriptor, f"{ns}transport_id").text = transport
        ET.SubElement(descriptor, f"{ns}type").text = "UDPv4"
        ET.SubElement(descriptor, f"{ns}maxInitialPeersRange").text = str(LOCALHOST_PEER_IDS)
        if not peers:  # else every interface, as rmw_fastrtps's UDP under LOCALHOST
            allow = ET.SubElement(descriptor, f"{ns}interfaceWhiteList")
            ET.SubElement(allow, f"{ns}address").text = LOOPBACK
        # A unicast metatraffic locator of the default port keeps Fast DDS from making its
        # multicast one (rmw_fastrtps does the same under LOCALHOST).
        locators = ET.SubElement(builtin, f"{ns}metatrafficUnicastLocatorList")
        ET.SubElement(locators, f"{ns}locator")
        initial = ET.SubElement(builtin, f"{ns}initialPeersList")
        for address in (*peers, LOOPBACK):
            udp = ET.SubElement(ET.SubElement(initial, f"{ns}locator"), f"{ns}udpv4")
            ET.SubElement(udp, f"{ns}address").text = address
        user = ET.SubElement(rtps, f"{ns}userTransports")
        ET.SubElement(user, f"{ns}transport_id").text = transport
        ET.SubElement(rtps, f"{ns}useBuiltinTransports").text = "false"

    try:
        name = "udp-loopback"
        if peers:
            name = "udp-peers-" + hashlib.sha256(" ".join(peers).encode()).hexdigest()[:8]
        return _edited_copy(profile, name, edit, directory)
    except _AlreadyDone:
        return profile


# What a profile's default participant may set that without_shared_memory would override
# or clash with: its transports, and locators (under <rtps> or its <builtin>).
_TRANSPORT_TAGS = ("userTransports", "useBuiltinTransports")
_LOCATOR_TAGS = ("defaultUnicastLocatorList", "defaultMulticastLocatorList")
_BUILTIN_LOCATOR_TAGS = (
    "metatrafficUnicastLocatorList",
    "metatrafficMulticastLocatorList",
    "initialPeersList",
)


def _own_transport_setup(ns: str, rtps: ET.Element) -> str | None:
    """Why the default participant's <rtps> cannot be kept off shared memory by msbs (it
    sets transports or locators of its own), or None."""
    wanted = [(t, t) for t in (*_TRANSPORT_TAGS, *_LOCATOR_TAGS)]
    wanted += [(f"builtin/{ns}{t}", t) for t in _BUILTIN_LOCATOR_TAGS]
    for path, tag in wanted:
        if rtps.find(f"{ns}{path}") is not None:
            return f"its default participant sets <{tag}>: left as it is"
    return None


class _AlreadyDone(Exception):
    """profile_without_shared_memory's edit: the profile is one of its copies already."""


def without_shared_memory(
    environ: MutableMapping[str, str] | None = None, directory: Path | None = None
) -> str | None:
    """Set this process up to run without Fast DDS shared memory (call before rclpy.init).

    For a loop node's process (the module docstring says why). In `environ` (default:
    this process's environment; a copy of the profile goes to `directory`, default as
    _edited_copy's), by the discovery range in effect:

    - LOCALHOST (what `msbs run` sets): PROFILE_ENV names profile_without_shared_memory's
      copy of the profile in effect (with ROS_STATIC_PEERS's addresses as peers, if set),
      and ROS_AUTOMATIC_DISCOVERY_RANGE becomes SYSTEM_DEFAULT so that rmw_fastrtps takes
      that profile's transport and discovery (under LOCALHOST it adds a shared-memory
      transport of its own to every participant, and the static peers itself);
    - SUBNET, SYSTEM_DEFAULT or unset: FASTDDS_BUILTIN_TRANSPORTS=UDPv4 (Fast DDS's own
      transports, UDP only), unless the user set that variable;
    - OFF: nothing (no other participant is reached).

    Returns None when done (or not needed), else why the shared-memory transport stays
    (another RMW, a static peer that does not resolve, a profile of the user's that sets
    transports or locators, the user's FASTDDS_BUILTIN_TRANSPORTS), for the caller to say."""
    env = os.environ if environ is None else environ
    profile = use_profile(env)
    if profile is None:
        return f"RMW_IMPLEMENTATION {env.get('RMW_IMPLEMENTATION')!r} is not Fast DDS"
    # rcl (jazzy) still takes the deprecated ROS_LOCALHOST_ONLY=1 as LOCALHOST, over
    # ROS_AUTOMATIC_DISCOVERY_RANGE.
    localhost_only = env.get(LOCALHOST_ONLY_ENV, "").strip() == "1"
    scope = "LOCALHOST" if localhost_only else env.get(RANGE_ENV, "").strip()
    if scope == "OFF":
        return None
    if scope != "LOCALHOST":
        # Fast DDS's built-in transports, unless the profile sets its own.
        try:
            _, ns, _, rtps = _default_participant(Path(profile))
        except ValueError as exc:
            return str(exc)
        refused = _own_transport_setup(ns, rtps)
        if refused is not None:
            return f"Fast DDS profile {profile}: {refused}"
        chosen = env.get(BUILTIN_TRANSPORTS_ENV, "").strip()
        if chosen and chosen != "UDPv4":
            return f"{BUILTIN_TRANSPORTS_ENV}={chosen} is the user's"
        env[BUILTIN_TRANSPORTS_ENV] = "UDPv4"
        return None
    try:
        peers = static_peers(env.get(STATIC_PEERS_ENV, ""))
        copy = profile_without_shared_memory(Path(profile), directory, peers)
    except ValueError as exc:
        return str(exc)
    env[PROFILE_ENV] = str(copy)
    env[RANGE_ENV] = "SYSTEM_DEFAULT"
    env.pop(LOCALHOST_ONLY_ENV, None)  # else rcl takes it as LOCALHOST again: the copy does its job
    return None


def static_peers(value: str) -> tuple[str, ...]:
    """The IPv4 addresses of ROS_STATIC_PEERS `value` (';'-separated names or addresses),
    each resolved to its first IPv4 address as rmw_fastrtps does; ValueError naming one
    that does not resolve."""
    out = []
    for name in (n.strip() for n in value.split(";")):
        if not name:
            continue
        try:
            out.append(str(socket.getaddrinfo(name, None, socket.AF_INET)[0][4][0]))
        except (OSError, IndexError):
            raise ValueError(f"{STATIC_PEERS_ENV}: {name!r} does not resolve to IPv4") from None
    return tuple(out)


def maps_shared_memory(pid: int | None = None) -> bool | None:
    """Whether process `pid` (default: this one) maps a Fast DDS shared-memory segment
    (/dev/shm/fastrtps_*: a participant with that transport maps its own as it starts);
    None where /proc cannot tell. spin_nodes checks its process with it after rclpy.init:
    it catches every way the setup above can fail to take (Fast DDS refusing a profile,
    a variable it did not foresee)."""
    try:
        maps = Path(f"/proc/{pid or os.getpid()}/maps").read_text()
    except OSError:
        return None
    return "/dev/shm/fastrtps_" in maps


def respawn_participant_id(respawn: int) -> int | None:
    """The participant id of the run's `respawn`-th process started again (1-based):
    FIRST_RESPAWN_ID + `respawn` - 1, or None from LOCALHOST_PEER_IDS on."""
    participant_id = FIRST_RESPAWN_ID + respawn - 1
    return participant_id if FIRST_RESPAWN_ID <= participant_id < LOCALHOST_PEER_IDS else None


def respawn_environment(
    respawn: int, environ: Mapping[str, str] | None = None, directory: Path | None = None
) -> dict[str, str] | None:
    """The environment for the run's `respawn`-th process started again (1-based, over
    the whole run): `environ` (default this process's) with PROFILE_ENV naming a copy of
    the profile in effect whose participant id is FIRST_RESPAWN_ID + `respawn` - 1 (the
    module docstring says why). None, to start it as before, for another RMW or once the
    ids below LOCALHOST_PEER_IDS are used up; ValueError (profile_with_participant_id's)
    if the copy cannot be made."""
    env = dict(os.environ if environ is None else environ)
    participant_id = respawn_participant_id(respawn)
    profile = use_profile(env)
    if profile is None or participant_id is None:
        return None
    env[PROFILE_ENV] = str(profile_with_participant_id(participant_id, Path(profile), directory))
    return env
