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
"""

from __future__ import annotations

import os
from collections.abc import MutableMapping
from pathlib import Path

__all__ = ["PROFILE", "PROFILE_ENV", "use_profile"]

PROFILE = Path(__file__).with_name("fastdds_profile.xml")
PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"
# The RMW implementations that read Fast DDS profiles (no RMW_IMPLEMENTATION: Jazzy's
# default, rmw_fastrtps_cpp).
FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")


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
