"""What `msbs run` prints at the end of a run: the summary in lines (or JSON, by the
caller), its verdict (msbs_report.verdict), and which of each node's /diagnostics keys
it keeps (the verdict's among them)."""

from __future__ import annotations

import argparse
from typing import cast

from msbs.analysis import metrics
from msbs_report import choices
from msbs_report.verdict import EXIT_ERROR

__all__ = [
    "KEEP",
    "OPTIONAL",
    "RIG_SCENARIO",
    "fmt",
    "node_lines",
    "print_summary",
    "print_verdict",
    "ran_scenario",
]

# The load of a `--rig` run: the rig's own (rig_emulator --scenario, or the tunnel's). The
# rig protocol does not carry it (docs/rig-protocol.md), so the host cannot name it, and
# its own --scenario, which reaches no node on a rig, must not be claimed for the run.
RIG_SCENARIO = "rig"

# The /diagnostics keys of each node kept in the summary (besides sent:*, loop_* and
# sample_to_command_*).
KEEP = (
    "mean_rate_hz",
    "deadline_misses",
    "late_commands",
    "lockstep_timeouts",
    "skipped_samples",
    "stale_events",
    "invalid_samples",
    "saturated_cycles",
    "safe_cycles",
    "scheduling",
    "cpu_dma_latency",
    "jitter_p99_us",
    "jitter_max_us",
    "malformed_messages",
    "step",
    "sample",
    "lockstep_resends",
    "monitor_waits",
    "resent_outputs",
    "joined_late",
    "joined_at_step",
    "rejoin_resets",
    "process_cpu_per_cycle_us",
    # the plant side's guard (msbs.runtime.coil_guard) and the verdict (msbs_report.verdict)
    "in_gap",
    "estopped",
    "estop_reason",
    "watchdog_trips",
    "safe_steps",
    "safe_output_steps",
    "degraded_steps",
    "refused_commands",
    "refused_writers",
    "refused_unseen",
    "unseen_commands",
    "degraded_cycles",
    "held_samples",
    "held_commands",
    "bound_writer",
    "coil",
    # the sample index (estimator and controller): a second writer's samples show here
    "index_resyncs",
    "invalid_indices",
    "late_samples",
    "duplicate_samples",
    # the plausibility refusals (estimator and controller)
    "out_of_range_positions",
    "compensation_refusals",
    "implausible_forces",
    "implausible_rates",
    "estimator_reinits",
    "last_refusal",
    # the balance's quality
    "withheld_readings",
    "lost_samples",
    "unbridged_gaps",
    "noise_pct_fs",
)


def node_lines(diag: dict[str, dict[str, str]]) -> dict[str, dict[str, str]]:
    """Per node (by /diagnostics status name), the kept keys of its last report."""
    out = {}
    for name, kv in sorted(diag.items()):
        out[name] = {
            k: v
            for k, v in kv.items()
            if k in KEEP or k.startswith(("sent:", "loop_", "sample_to_command_"))
        }
    return out


def ran_scenario(args: argparse.Namespace) -> str:
    """The scenario a run took, as its summary and its bag name it: the host's
    --scenario, or RIG_SCENARIO on a rig (--rig), whose load the rig decides."""
    return RIG_SCENARIO if getattr(args, "rig", None) else str(args.scenario)


def fmt(v: object) -> str:
    """A summary value as printed: floats to 3 decimals, and a value that is not known
    (None: no data for it) as "n/a", never Python's None."""
    if v is None:
        return "n/a"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def _node_value(v: str) -> str:
    """A node's /diagnostics value as the text summary prints it: an empty one (no
    refusal, no reason, no writer) "none", a figure with no samples ("nan", "None")
    "n/a"; the JSON keeps the node's own strings."""
    if v == "":
        return "none"
    return "n/a" if v in ("nan", "None") else v


# Printed only when the summary has them (a bag, a note, ...): absent is not "n/a".
OPTIONAL = (
    "monitor_missed_states",
    "bag",
    "note",
    "final_reports_missing",
    "ros_domain_id",
    "discovery_range",
)


def print_summary(s: dict[str, object]) -> None:
    """The run's summary, one line per figure and per node, then its verdict."""
    what = choices.header(
        str(s["preset"]),
        str(s["scenario"]),
        str(s["controller"]),
        cast(float, s["planned_steps"]) * cast(float, s["dt"]),
    )
    rig = f", rig at {s['rig']}" if s.get("rig") else ""
    print(f"{'ran':>24}: {what}, {s['mode']}{rig}, --compose {s.get('compose')}")
    keys = [
        "steps",
        "planned_steps",
        "complete",
        "held_in_gap",
        "small_signal_stable",
        *metrics.KEYS,
        "sim_s",
        "wall_s",
        "steps_per_s",
    ]
    if s["mode"] == "real time":
        keys += ["commands_in_time_pct", "safe_output_cycles"]
    keys += [k for k in OPTIONAL if s.get(k) is not None]
    for k in keys:
        text = fmt(s.get(k))
        if k in ("commands_in_time_pct", "safe_output_cycles") and s.get(k) is None:
            text += " (the node's final diagnostics did not arrive: not known)"
        elif s.get(k) is None:
            text = metrics.not_known(k, s)
        print(f"{k:>24}: {text}")
    nodes = cast("dict[str, dict[str, str]]", s["nodes"])  # node_lines(): name -> key -> value
    for name, kv in nodes.items():
        print(f"{name:>24}: " + " ".join(f"{k}={_node_value(v)}" for k, v in kv.items()))
    rec = s.get("recording")
    if isinstance(rec, dict):
        print(
            f"{'recorded':>24}: "
            + " ".join(f"{t}={n}/{rec['sent'][t]}" for t, n in sorted(rec["recorded"].items()))
        )
        if rec["lost"]:
            print(f"{'LOST':>24}: " + " ".join(f"{t}={n}" for t, n in rec["lost"].items()))
    if s.get("exit_code") == EXIT_ERROR and s.get("failure"):
        print(f"{'runner failed':>24}: {s['failure']}")
    print_verdict(s.get("verdict"), s.get("exit_code"))


def print_verdict(verdict: object, code: object = None) -> None:
    """The verdict's lines: "ok", or "FAILED" and one line per failure (kind: text)."""
    if not isinstance(verdict, dict):
        return
    exit_text = f" (exit {code})" if code is not None else ""
    limit = verdict.get("late_commands_limit_pct")
    late = f"; late commands allowed up to {limit:g} %" if isinstance(limit, float) else ""
    if verdict["status"] == "ok":
        print(f"{'verdict':>24}: ok{exit_text}{late}")
        return
    print(f"{'verdict':>24}: FAILED{exit_text}{late}")
    for f in verdict["failures"]:
        print(f"{f['kind']:>24}: {f['text']}")
