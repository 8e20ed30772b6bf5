"""The truth at the end of a run (issue 22, item 4): whether a run of the graph failed,
and why, as one pure function of its summary (`judge`), shared by `msbs run` (its
summary's `verdict` and its exit code) and `msbs report` (the same summary rebuilt from
what a bag holds, msbs_report.report.bag_verdict).

A run **fails** when, in any mode:

- the rod left the coil gap: a plant state with `in_gap` false, or the plant's last
  /diagnostics `in_gap` false;
- the safe state was entered: `watchdog_trips` or `safe_steps` of the plant's last report
  above 0 (its command watchdog ramped the coil to 0 V, or a latch held it there:
  msbs.runtime.coil_guard), or `safe_output_steps` (the controller's own safe output, 0 V
  for a stale or invalid input, reached the coil);
- an e-stop latched: the plant's `estopped` (with `estop_reason`);
- a node was lost and not brought back: a process of the graph exited during the run and
  was not running at its end (`lost_nodes`, made by the runner: without --respawn the
  first exit ends the run; with it, a restarted process that is gone again at the end);
- in real time, more than `late_commands_limit` % of the commands missed their period:
  the plant's `late_commands` over its `step` count (lockstep has no deadlines: the plant
  waits for each command);
- no report of the plant arrived at all (none of the above can be known).

Not failures, shown in the summary: the plant's `degraded_steps` and the controller's
`degraded_cycles` (a late command held within the bound, `command_hold`), and
`refused_commands` (commands of a writer other than the bound controller, refused: the
guard did its job). A key the plant does not send yet counts as 0 / false.

`msbs run` exits with one of the EXIT_* codes below (docs/running.md, "The end of a
run: verdict and exit codes").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from msbs.params import ParamTable, spec

__all__ = [
    "EXIT_ERROR",
    "EXIT_FAILED",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_REFUSED",
    "KINDS",
    "VERDICT_PARAMS",
    "Failure",
    "exit_code",
    "failure_text",
    "judge",
    "plant_report",
    "verdict_record",
]

EXIT_OK = 0  # ran to the end and passed its verdict
# The runner could not run or watch the run (an executable missing, the plant not starting
# or not reaching its last step in time, the bag losing messages, a process that crashed
# on the way out before its final report, a crash of msbs itself).
EXIT_ERROR = 1
EXIT_REFUSED = 2  # bad arguments or parameters: refused before anything started
EXIT_FAILED = 3  # the run happened and failed its verdict (judge)
EXIT_INTERRUPTED = 130  # Ctrl-C or SIGTERM (the verdict of the part that ran is shown)

# The kinds of failure, in the order judge() lists them.
KINDS = ("no_report", "left_gap", "safe_state", "estop", "node_lost", "late_commands")

VERDICT_PARAMS = ParamTable(
    (
        spec(
            "late_commands_limit",
            "%",
            5.0,
            0.0,
            100.0,
            "real time: a run fails when more than this share of its commands missed their "
            "period (the plant's late_commands over its steps); 100 never fails on lateness. "
            "Lockstep has no deadlines",
        ),
    )
)


@dataclass(frozen=True)
class Failure:
    """One reason a run failed: its kind (one of KINDS) and a sentence naming it."""

    kind: str
    text: str


def plant_report(nodes: Mapping[str, Mapping[str, str]]) -> Mapping[str, str] | None:
    """The plant's last /diagnostics (status name ending in "plant": plant_sim's and the
    hardware bridge's), or None if there is none."""
    for name, kv in nodes.items():
        if name.endswith("plant"):
            return kv
    return None


def _int(kv: Mapping[str, str], key: str) -> int:
    """A count from a diagnostic KeyValue; 0 when the node does not send it."""
    try:
        return int(float(kv.get(key, "0")))
    except ValueError:
        return 0


def _flag(kv: Mapping[str, str], key: str, missing: bool = False) -> bool:
    """A flag from a diagnostic KeyValue ("True"/"true"/"1"); `missing` if not sent."""
    value = kv.get(key)
    return missing if value is None else value.strip().lower() in ("true", "1")


def judge(summary: Mapping[str, Any], late_limit_pct: float) -> list[Failure]:
    """Every reason the run of `summary` failed (empty: it passed), in KINDS order.

    `summary` is `msbs run`'s (or report.bag_verdict's rebuilt one): `mode` ("real time"
    or "lockstep"), `held_in_gap` (every state seen in the gap), optionally
    `left_gap_at_step` and `dt` [s], `nodes` (per /diagnostics status name its last
    report's key -> value strings) and `lost_nodes` (per process lost and not brought
    back: `process`, `exit_code`, `at_step`, `restarts`). `late_limit_pct` is
    `late_commands_limit` [%], applied in real time only."""
    out: list[Failure] = []
    nodes: Mapping[str, Mapping[str, str]] = summary.get("nodes") or {}
    plant = plant_report(nodes)
    if plant is None:
        out.append(
            Failure(
                "no_report",
                "no /diagnostics of the plant arrived: whether it entered its safe state, "
                "latched an e-stop or got its commands late is not known",
            )
        )
        plant = {}
    if summary.get("held_in_gap") is False or not _flag(plant, "in_gap", missing=True):
        out.append(_left_gap(summary))
    if (safe := _safe_state(plant)) is not None:
        out.append(safe)
    if _flag(plant, "estopped"):
        reason = plant.get("estop_reason", "").strip() or "no reason given"
        out.append(Failure("estop", f"an e-stop latched at the plant: {reason}"))
    out += [_node_lost(lost) for lost in summary.get("lost_nodes") or ()]
    if (late := _late_commands(summary, plant, late_limit_pct)) is not None:
        out.append(late)
    return out


def _left_gap(summary: Mapping[str, Any]) -> Failure:
    """The rod left the coil gap, at the step (and time) the summary names if it does."""
    at = summary.get("left_gap_at_step")
    dt = summary.get("dt")
    where = ""
    if isinstance(at, int):
        where = f" at step {at}" + (f" ({at * dt:.3f} s)" if isinstance(dt, float) else "")
    return Failure("left_gap", f"the rod left the coil gap{where}")


def _safe_state(plant: Mapping[str, str]) -> Failure | None:
    """The plant's safe policy (watchdog trips, safe steps) or the controller's safe
    output reached the coil; None if neither did."""
    trips, safe = _int(plant, "watchdog_trips"), _int(plant, "safe_steps")
    own = _int(plant, "safe_output_steps")
    if not (trips or safe or own):
        return None
    said = []
    if trips or safe:
        why = f", {trips} command watchdog trip{'s' if trips != 1 else ''}" if trips else ""
        said.append(
            f"the plant applied its safe policy for {safe} steps (the coil ramped to "
            f"0 V or held there{why})"
        )
    if own:
        said.append(f"the controller's safe output (0 V) reached the coil for {own} steps")
    return Failure("safe_state", "; ".join(said))


def _node_lost(lost: Mapping[str, Any]) -> Failure:
    """A process lost and not brought back (run_graph's `lost_nodes` entry)."""
    restarts = int(lost.get("restarts") or 0)
    again = f" after {restarts} restart{'s' if restarts != 1 else ''}" if restarts else ""
    step = lost.get("at_step")
    when = f" at step {step}" if isinstance(step, int) and step >= 0 else ""
    return Failure(
        "node_lost",
        f"{lost['process']} exited with {lost.get('exit_code')}{when}{again} and was "
        "not brought back",
    )


def _late_commands(
    summary: Mapping[str, Any], plant: Mapping[str, str], late_limit_pct: float
) -> Failure | None:
    """In real time: more than `late_limit_pct` % of the commands missed their period."""
    steps, late = _int(plant, "step"), _int(plant, "late_commands")
    if summary.get("mode") == "lockstep" or steps <= 0:
        return None
    pct = 100.0 * late / steps
    if not pct > late_limit_pct:
        return None
    return Failure(
        "late_commands",
        f"{late} of {steps} commands ({pct:.2f} %) missed their period, more "
        f"than the limit of {late_limit_pct:g} % (--late-limit)",
    )


def verdict_record(failures: Iterable[Failure], late_limit_pct: float | None) -> dict[str, object]:
    """The summary's `verdict`: `status` ok or failed, the `failures` (kind, text) and the
    late-command limit applied (None in lockstep)."""
    fs = list(failures)
    return {
        "status": "failed" if fs else "ok",
        "failures": [{"kind": f.kind, "text": f.text} for f in fs],
        "late_commands_limit_pct": late_limit_pct,
    }


def failure_text(failures: Iterable[Failure]) -> str:
    """The failures as one line ("" for none): the summary's `failure`."""
    return "; ".join(f.text for f in failures)


def exit_code(runner_error: bool, interrupted: bool, failures: Iterable[Failure]) -> int:
    """`msbs run`'s exit code: EXIT_ERROR when the runner itself failed (its figures may
    be incomplete), else EXIT_INTERRUPTED when stopped by a signal, else EXIT_FAILED when
    the verdict has failures, else EXIT_OK."""
    if runner_error:
        return EXIT_ERROR
    if interrupted:
        return EXIT_INTERRUPTED
    return EXIT_FAILED if list(failures) else EXIT_OK
