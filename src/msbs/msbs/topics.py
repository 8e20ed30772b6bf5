"""The loop's topics and links, and the start-up check on real matches; no rclpy.

Step 0 must reach every node, and every recorder or monitor that was asked for, so the
plant starts only once every link of the loop has matched at both ends. A DDS writer
delivers to a reader only once it has matched that reader (the graph showing both names
is not enough: endpoint matching completes seconds later on a loaded machine), and with
volatile durability what it sent before is lost to that reader. So each node reports, on
READINESS, how many readers each of its writers has matched (`out:<topic>`) and how many
writers each of its readers has matched (`in:<topic>`); a recorder or monitor also lists
the loop topics it will read with `in:<topic>` = 0 until it has matched them, and how
many messages it has taken of each (`taken:<topic>`), which lockstep uses to keep a slow
recorder from falling behind the publishers' history. A recorder of every /msbs topic
says so with `in:* = 1`: every other /msbs topic a reporting node writes (the balance's
wrench) must then have matched it too.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

__all__ = [
    "BRIDGE_LINKS",
    "CLOCK",
    "COMMAND",
    "CURRENT",
    "DIAGNOSTICS",
    "ESTIMATE",
    "LOOP_LINKS",
    "LOOP_PARAMETERS",
    "LOOP_TOPICS",
    "POSITION",
    "READINESS",
    "SIXDOF_BALANCE",
    "SIXDOF_COMMAND",
    "SIXDOF_CURRENT",
    "SIXDOF_ESTIMATE",
    "SIXDOF_LOOP_LINKS",
    "SIXDOF_LOOP_TOPICS",
    "SIXDOF_POSE",
    "SIXDOF_STATE",
    "STATE",
    "missing_links",
    "parse_report",
    "recorder_lag",
]

# Topics (absolute: a namespace or remap on one node must not silently split the loop).
STATE = "/msbs/plant/state"
CURRENT = "/msbs/coil/current"
POSITION = "/msbs/ccd/position"
ESTIMATE = "/msbs/estimator/disturbance"
COMMAND = "/msbs/controller/command"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
READINESS = "/msbs/graph/readiness"
# Each loop node's current parameter values, latched (msbs_graph.loop_values).
LOOP_PARAMETERS = "/msbs/graph/loop_parameters"

LOOP_TOPICS = (STATE, CURRENT, POSITION, ESTIMATE, COMMAND)

# (topic, writer node, reader node) of every link of the control loop.
LOOP_LINKS: tuple[tuple[str, str, str], ...] = (
    (STATE, "plant", "ccd_sensor"),
    (CURRENT, "plant", "disturbance_estimator"),
    (CURRENT, "plant", "controller"),
    (POSITION, "ccd_sensor", "disturbance_estimator"),
    (POSITION, "ccd_sensor", "controller"),
    (ESTIMATE, "disturbance_estimator", "controller"),
    (COMMAND, "controller", "plant"),
)

# The 6-DOF graph (issue 24, docs/model-6dof.md Section 15): its own namespace, so the
# one-axis graph's topics and types stay as they are. Node names are the one-axis graph's
# where the role is the same (the plant gates the start, the runner reads them by name);
# C1 is `pose_sensor`.
SIXDOF_STATE = "/msbs/sixdof/plant/state"  # SixDofPlantState
SIXDOF_CURRENT = "/msbs/sixdof/coil/currents"  # CoilCurrents
SIXDOF_POSE = "/msbs/sixdof/c1/pose"  # PoseMeasurement
SIXDOF_ESTIMATE = "/msbs/sixdof/estimator/wrench"  # WrenchEstimate
SIXDOF_COMMAND = "/msbs/sixdof/controller/commands"  # CoilCommands
# The 6-DOF balance's measured wrench (geometry_msgs/WrenchStamped; not a loop link).
SIXDOF_BALANCE = "/msbs/sixdof/balance/wrench"

SIXDOF_LOOP_TOPICS = (SIXDOF_STATE, SIXDOF_CURRENT, SIXDOF_POSE, SIXDOF_ESTIMATE, SIXDOF_COMMAND)

SIXDOF_LOOP_LINKS: tuple[tuple[str, str, str], ...] = (
    (SIXDOF_STATE, "plant", "pose_sensor"),
    (SIXDOF_CURRENT, "plant", "disturbance_estimator"),
    (SIXDOF_CURRENT, "plant", "controller"),
    (SIXDOF_POSE, "pose_sensor", "disturbance_estimator"),
    (SIXDOF_POSE, "pose_sensor", "controller"),
    (SIXDOF_ESTIMATE, "disturbance_estimator", "controller"),
    (SIXDOF_COMMAND, "controller", "plant"),
)

# The hardware bridge stands in for the plant and the CCD (the rig measures x itself).
BRIDGE_LINKS: tuple[tuple[str, str, str], ...] = tuple(
    (t, "plant" if w == "ccd_sensor" else w, r) for t, w, r in LOOP_LINKS if t != STATE
)

Report = Mapping[str, int]


def parse_report(values: Iterable[tuple[str, str]]) -> dict[str, int]:
    """A readiness report's key/value strings as counts (other keys are left out)."""
    out = {}
    for key, value in values:
        if key.startswith(("in:", "out:", "taken:", "sent:")):
            try:
                out[key] = int(value)
            except ValueError:
                continue
    return out


def missing_links(
    reports: Mapping[str, Report],
    monitors: Iterable[str] = (),
    links: Iterable[tuple[str, str, str]] = LOOP_LINKS,
) -> list[str]:
    """What still keeps the loop from starting, in words; empty when every link of
    `links` and every input of each named monitor has matched at both ends.

    `reports` maps a node name to its latest readiness report. A writer must have
    matched as many readers as the loop and the monitors have on its topic."""
    links = tuple(links)
    missing: list[str] = []
    readers: dict[str, int] = {}
    writer_of: dict[str, str] = {}
    for topic, writer, _reader in links:
        readers[topic] = readers.get(topic, 0) + 1
        writer_of[topic] = writer
    for name in monitors:
        report = reports.get(name)
        if report is None:
            missing.append(f"{name} (no readiness report yet)")
            continue
        for key, n in report.items():
            topic = key[3:]
            if key.startswith("in:") and topic in writer_of:
                readers[topic] += 1
                if n < 1:
                    missing.append(f"{topic} -> {name}")
    # Outputs beyond the loop's (the balance's wrench, the plant's /clock) go to every
    # monitor that records every /msbs topic (`in:*`); it lists them once subscribed.
    recorders = [n for n in monitors if reports.get(n, {}).get("in:*")]
    for node, report in sorted(reports.items()):
        for key, n in report.items():
            topic = key[4:]
            if not key.startswith("out:") or topic in writer_of or topic == READINESS:
                continue
            # /clock only for a recorder on sim time, which lists it.
            takers = [
                m for m in recorders if topic.startswith("/msbs/") or "in:" + topic in reports[m]
            ]
            for name in takers:
                if reports[name].get("in:" + topic, 0) < 1:
                    missing.append(f"{topic} -> {name}")
            if n < len(takers):
                missing.append(f"{topic}: {node} matched {n} of {len(takers)} readers")
    for topic, writer, reader in links:
        w, r = reports.get(writer), reports.get(reader)
        if w is None:
            missing.append(f"{writer} (no readiness report yet)")
        elif w.get("out:" + topic, 0) < readers[topic]:
            missing.append(
                f"{topic}: {writer} matched {w.get('out:' + topic, 0)} of {readers[topic]} readers"
            )
        if r is None:
            missing.append(f"{reader} (no readiness report yet)")
        elif r.get("in:" + topic, 0) < 1:
            missing.append(f"{topic} -> {reader}")
    return sorted(set(missing))


def recorder_lag(sent: int, reports: Mapping[str, Report], monitors: Iterable[str]) -> int:
    """How many messages the slowest monitor is behind `sent` (the plant's state count).

    Judged on the state, the topic `sent` counts, when a monitor reads it: it takes every
    topic in the same loop, so its state reader says how far behind it is. The other loop
    topics carry about one message per step but drift from the state's count: a resend
    makes the nodes republish more than the plant resent, and a restarted node's lost
    outputs are never sent again (after 44 SIGKILLs of a lockstep estimator with --respawn
    the runner's estimate count stayed 1005 behind the state's, and the plant, waiting for
    that lag to halve, never stepped again). A monitor without the state: its slowest loop
    topic."""
    lag = 0
    for name in monitors:
        report = reports.get(name, {})
        read = [t for t in LOOP_TOPICS if "in:" + t in report]
        gauge = [STATE] if STATE in read else read
        counts = [n for n in (report.get("taken:" + t) for t in gauge) if n is not None]
        if counts:
            lag = max(lag, sent - min(counts))
    return lag
