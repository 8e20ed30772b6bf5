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
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Mapping, MutableMapping
from pathlib import Path

__all__ = [
    "FIRST_RESPAWN_ID",
    "LOCALHOST_PEER_IDS",
    "PROFILE",
    "PROFILE_ENV",
    "profile_with_participant_id",
    "respawn_environment",
    "respawn_participant_id",
    "use_profile",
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


def profile_with_participant_id(
    participant_id: int, profile: Path, directory: Path | None = None
) -> Path:
    """A copy of the Fast DDS profile file `profile` whose default participant profile
    (added if it has none) has `<rtps><participantID>` = `participant_id`, written to
    `directory` (default: a per-user folder under the temporary directory) under a name
    given by both, so concurrent runs share it; its path. ValueError naming the file if
    `profile` cannot be read as a Fast DDS profile or the copy cannot be written."""
    if not 0 <= participant_id < 120:
        # Port 7400 + 250 x domain + 11 + 2 x id must stay inside the domain's block.
        raise ValueError(f"participant id {participant_id}: must be 0-119")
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
            {"profile_name": "msbs_respawned", "is_default_profile": "true"},
        )
    rtps = participant.find(f"{ns}rtps")
    if rtps is None:
        rtps = ET.SubElement(participant, f"{ns}rtps")
    pid = rtps.find(f"{ns}participantID")
    if pid is None:
        pid = ET.SubElement(rtps, f"{ns}participantID")
    pid.text = str(participant_id)
    if ns:  # written back as the default namespace, not as "ns0:" (Fast DDS reads names)
        ET.register_namespace("", ns[1:-1])
    folder = directory or Path(tempfile.gettempdir()) / f"msbs-fastdds-{os.getuid()}"
    digest = hashlib.sha256(str(profile.resolve()).encode()).hexdigest()[:8]
    out = folder / f"participant{participant_id}-{digest}.xml"
    partial = out.with_suffix(f".{os.getpid()}.part")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tree.write(partial, encoding="UTF-8", xml_declaration=True)
        os.replace(partial, out)  # whole or not at all, for a run starting beside this one
    except OSError as exc:
        raise ValueError(f"Fast DDS profile {out}: cannot be written ({exc})") from None
    return out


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
