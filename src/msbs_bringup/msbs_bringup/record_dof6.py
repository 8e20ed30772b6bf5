"""`msbs run --dof 6 [--lockstep] --bag DIR`: the 6-DOF run recorded to a rosbag2 bag
(docs/model-6dof.md Section 19).

The one-axis graph's `recorder` node (msbs_bringup.recorder_node) records the 6-DOF loop's
five topics (msbs.topics.SIXDOF_LOOP_TOPICS) and /diagnostics, asked for by name
(msbs_report.report_dof6.RECORDED): the 6-DOF messages are in msbs_bag's typestore with every
msbs_interfaces message, and the recorder reports the 6-DOF topics as not matched until they
are, so the plant's step 0 waits for it (`wait_for` names it). On sim time, as the one-axis
lockstep bag: every message is stored at its header stamp (step k at k T_s).

It starts before the nodes and stops after them, once the runner has their final reports,
so it takes everything they sent (a node's close waits for its last messages to be
acknowledged). Then the bag gets what produced it, as the one-axis bag (msbs_bag.meta: every
node's parameters, the command, the version) and the run's settings (msbs_bag.sixdof:
preset, scenario, controller, every value), and its messages are counted against the
plant's steps: each loop topic must hold steps 0..n-1; a topic that misses some is named
(with how many and the first) and fails the run (exit 1). The counts go beside the bag
(msbs-recording.json, as the one-axis run's).

In real time (msbs_bringup.run_dof6_realtime) the same recorder records the same topics,
on the system clock (no /clock: a message is stored at its publish time). In the composed
default it reads the loop topics in the loop trace's 20 ms batches, as the runner's
monitor does (recorder_node: what a lost batch held is counted per topic). A step the
plant made may be missing from a topic there (a late step its node skipped): the steps
each topic lacks are counted (`step_gaps`), not a loss. In both modes the bag is also
counted against what the nodes sent (`sent:<topic>` of their final /diagnostics:
msbs_report.report_dof6.sent_and_recorded): a topic the bag holds fewer messages of
than were sent is named, with how many, and fails the run (exit 1).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TextIO

import msbs_bag as bag
from msbs.params import ParamTable, Value
from msbs.topics import SIXDOF_LOOP_TOPICS
from msbs_bag import meta as bag_meta
from msbs_bag import sixdof as bag6
from msbs_bag.fields import read_fields
from msbs_bringup.processes import NodeProcess, RunError, executable, stop_all
from msbs_report.report_dof6 import REAL_TIME, RECORDED, STEP_FIELDS, sent_and_recorded

__all__ = ["RECORDER", "RECORDING_FILE", "Recording", "full_parameters", "recorder_argv"]

RECORDER = "recorder"  # the recorder node's name, as `wait_for` names it
RECORDING_FILE = "msbs-recording.json"  # msbs_bringup.run_graph.RECORDING_FILE's name


def recorder_argv(args: argparse.Namespace) -> list[str]:
    """The recorder's command line for --bag (RunError for a path that exists or whose
    parent does not), its topics named, on sim time in lockstep."""
    path = Path(args.bag)
    if path.exists():
        raise RunError(f"--bag {path}: exists already; choose a new directory")
    if not path.parent.is_dir():
        raise RunError(f"--bag {path}: its parent directory {path.parent} does not exist")
    argv = [str(executable("msbs_bringup", "recorder")), "--ros-args"]
    argv += ["-p", f"output:={path}", "-p", "discovery_period:=0.2"]
    argv += ["-p", f"topics:=[{', '.join(RECORDED)}]"]
    if getattr(args, "lockstep", False):  # real time has no /clock: the publish times
        argv += ["-p", "use_sim_time:=true"]
    if getattr(args, "storage", None):
        argv += ["-p", f"storage:={args.storage}"]
    return argv


def full_parameters(
    values: dict[str, object], extra: dict[str, object], tables: dict[str, ParamTable]
) -> dict[str, dict[str, Value]]:
    """Every parameter of each node's table with the value it ran with (the run's value,
    a node-only `extra`, else the preset's default): what the bag says produced it."""
    preset = str(values["preset"])
    out: dict[str, dict[str, Value]] = {}
    for node, table in tables.items():
        params: dict[str, Value] = {}
        for s in table:
            if s.name in extra:
                params[s.name] = s.check(extra[s.name])
            elif s.name in values:
                params[s.name] = s.check(values[s.name])
            else:
                params[s.name] = s.default_for(preset)
        out[node] = params
    return out


class Recording:
    """The recorder process of one 6-DOF run and what its bag is stamped with."""

    def __init__(
        self,
        args: argparse.Namespace,
        values: dict[str, object],
        parameters: dict[str, dict[str, Value]],
    ) -> None:
        self.args = args
        self.mode = "lockstep" if getattr(args, "lockstep", False) else REAL_TIME
        self.path = Path(args.bag)
        self.values = values
        self.parameters = parameters
        self.argv = recorder_argv(args)
        self.process: NodeProcess | None = None
        self.summary: dict[str, object] = {"path": str(self.path)}

    def start(self, log: TextIO, priority: int = 0) -> NodeProcess:
        """Start the recorder (before the nodes: the plant waits for it), at SCHED_FIFO
        `priority` if given (real time: the runner's, below the loop); its process."""
        self.process = NodeProcess(RECORDER, self.argv, log, priority)
        self.process.start()
        return self.process

    def stop(self, idle: Callable[[float], None] | None = None) -> None:
        """Stop the recorder (SIGINT: it takes what is queued and closes the bag)."""
        if self.process is not None:
            stop_all([self.process], grace_s=30.0, idle=idle)

    def finish(
        self, steps: int, diagnostics: Mapping[str, Mapping[str, str]] | None = None
    ) -> list[str]:
        """Stamp the closed bag (the nodes' parameters, the run's settings) and count its
        messages against the plant's `steps` (lockstep: each loop topic every step; real
        time: the steps lacked, `step_gaps`) and against what the nodes sent (their last
        `diagnostics`: `sent`, per topic sent/recorded/lacking); the losses, in words ([]
        none). The counts are in `summary` and beside the bag (RECORDING_FILE)."""
        code = None if self.process is None else self.process.returncode
        if code not in (0, None) or not (self.path / "metadata.yaml").is_file():
            return [f"the recorder exited with {code} and left no closed bag at {self.path}"]
        bag_meta.stamp(self.path, self.parameters, self._command())
        bag6.stamp_run(self.path, self._run_record(steps))
        counts = {t: i.count for t, i in bag.bag_info(self.path).topics.items()}
        got = read_fields(self.path, {t: [f] for t, f in STEP_FIELDS.items() if t in counts})
        k = {t: got[t][f] for t, f in STEP_FIELDS.items() if t in got}
        gaps, repeats = bag6.count_problems(SIXDOF_LOOP_TOPICS, counts, k, steps)
        sent = sent_and_recorded(diagnostics or {}, counts)
        lacking = [
            f"{t}: the bag holds {c['recorded']} of the {c['sent']} messages sent, "
            f"{c['lacking']} lacking"
            for t, c in sent.items()
            if c["lacking"]
        ]
        losses = lacking + (gaps if self.mode != REAL_TIME else [])
        size = sum(f.stat().st_size for f in self.path.iterdir() if f.is_file())
        self.summary.update(steps=steps, counts=counts, bytes=size, lost=losses, repeated=repeats)
        self.summary.update(sent=sent, step_gaps=gaps if self.mode == REAL_TIME else [])
        (self.path / RECORDING_FILE).write_text(json.dumps(self.summary, indent=1) + "\n")
        return losses

    def _command(self) -> str:
        """The command in words, as the one-axis bag's (msbs_bag.meta.COMMAND_KEY)."""
        from msbs_bringup.sim_dof6 import header

        return f"msbs run: {header(self.args)}, {self.mode}"

    def _run_record(self, steps: int) -> dict[str, object]:
        """What msbs_bag.sixdof.stamp_run keeps: the run's choices and every value."""
        a = self.args
        return {
            "dof": 6,
            "mode": self.mode,
            "preset": a.preset,
            "scenario": a.scenario,
            "controller": a.controller,
            "duration_s": float(a.duration),
            "seed": a.seed,
            "set": list(a.set),
            "steps": steps,
            "values": dict(self.values),
        }
