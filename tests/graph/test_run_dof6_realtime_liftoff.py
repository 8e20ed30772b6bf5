"""`msbs run --dof 6 --scenario liftoff` in real time (msbs_bringup.run_dof6_realtime, the
composed default at 2 kHz; docs/model-6dof.md Sections 17 and 18): the rod rests on its
support, the coils lift it 5 mm to hover in every axis, and it takes the 0.098 N x step.

Judged from outside the nodes: the runner's JSON is computed from the plant's states as
the runner's monitor recorded them (the `liftoff` block from the true pose, the voltage
peaks from the voltages the plant applied, state k + 1's `voltage` over period k) and the
plant's final report (its coil guard). The bounds are generous (the offline run's figures
are microns; ten times those and more are allowed), with one exact check: composed, the
in-process chain state -> C1 -> estimator, controller -> command runs within the tick that
published the state, so when no command was late the plant applied each step's own command
and its physics is the offline loop's (loads and lift reference at t = k T_s): the pose,
hence every lift-off figure of the pose, equals `msbs sim --dof 6`'s.

3.5 s of the rig preset (the seed's Figure 10 case): the lift from 0.5 s to 1.5 s, the x
step at 3.0 s, whose swing peaks within 0.3 s (0.886 mm offline).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest
from host_witness import retried_on_host_stall
from realtime_run import MsbsRun

pytestmark = pytest.mark.slow

CASE = ("--dof", "6", "--scenario", "liftoff", "--preset", "rig", "--duration", "3.5")
HOLD = ("--set", "command_hold=0.1")  # a loaded 2-core host stalls the loop tens of ms
STEPS = 7000  # 3.5 s at 2 kHz
LIFT_MM = 5.0  # support_z -5 mm below the hover pose (docs Section 18)
# The lift-off figures that are functions of the true pose alone (the rest: voltages).
POSE_KEYS = (
    "rest_pose",
    "lift_height_mm",
    "liftoff_s",
    "contact_s",
    "touchdowns",
    "rise_time_5pct_s",
    "overshoot_mm",
    "lift_max_dev",
    "step_max_dev",
)


def _exe() -> str:
    exe = shutil.which("msbs")
    assert exe, "msbs is not on PATH (run the tests through scripts/in-env)"
    return exe


def _offline() -> dict[str, Any]:
    """`msbs sim --dof 6` of CASE: the offline loop's JSON."""
    sim = subprocess.run(
        [_exe(), "sim", *CASE, "--json"], capture_output=True, text=True, timeout=300
    )
    assert sim.returncode == 0, sim.stderr[-2000:]
    out: dict[str, Any] = json.loads(sim.stdout)
    return out


@pytest.fixture(scope="module")
def offline() -> dict[str, Any]:
    return _offline()


def _within(devs: dict[str, float], mm: float, mrad: float) -> dict[str, float]:
    """The axes of `devs` (liftoff_metrics' per-axis deviations) beyond the bounds."""
    return {k: v for k, v in devs.items() if v > (mm if k.endswith("_mm") else mrad)}


def _check_held(out: dict[str, Any]) -> None:
    """The run held the rod, passed its verdict, and the plant's guard applied every
    command (no safe step, no watchdog, no latch)."""
    graph = out["graph"]
    assert out["held_in_gap"] is True and out["lost"] is None, out.get("failure")
    assert out["verdict"]["failures"] == [], out["verdict"]
    assert graph["compose"] == "all" and graph["steps"] == STEPS, graph
    guard = graph["plant_guard"]
    assert guard["estopped"] == "false" and guard["watchdog_trips"] == "0", guard
    assert guard["safe_steps"] == "0" and guard["safe_output_steps"] == "0", guard
    assert set(graph["monitor_missed"].values()) == {0}, graph["monitor_missed"]
    assert all(a["held_in_gap"] for a in out["axes"].values()), out["axes"]


def _check_lift(lift: dict[str, Any]) -> None:
    """At rest on the support, then lifted along the ramp to hover in every axis, then
    the x step taken (module docstring; offline: microns and 0.1 mrad, x 0.89 mm)."""
    rest_z_mm = lift["rest_pose"][2] * 1e3
    assert rest_z_mm == pytest.approx(-LIFT_MM, abs=0.1), lift["rest_pose"]
    assert lift["lift_height_mm"] == pytest.approx(LIFT_MM, abs=0.25), lift
    # It rested on the support at first, and left it for good before the ramp's end.
    assert lift["contact_s"] > 0.0 and lift["touchdowns"] >= 1, lift
    assert lift["liftoff_s"] is not None and 0.05 < lift["liftoff_s"] < 1.5, lift
    assert lift["rise_time_5pct_s"] is not None and lift["rise_time_5pct_s"] < 1.2, lift
    assert lift["overshoot_pct"] < 5.0, lift
    assert not _within(lift["lift_max_dev"], 0.05, 1.0), lift["lift_max_dev"]
    step = lift["step_max_dev"]
    assert 0.3 < step["x_mm"] < 3.0, step  # the DFCF's swing under the 0.098 N step
    assert not _within({k: v for k, v in step.items() if k != "x_mm"}, 0.05, 1.0), step
    # The applied voltages: the z coils (3, 7) carry the weight, none near the limit.
    peaks = lift["voltage_peak_V"]
    assert min(peaks[3], peaks[7]) > 1.0, peaks
    assert lift["voltage_peak_max_V"] < 0.5 * lift["u_max_V"], lift


def _check_offline(out: dict[str, Any], offline: dict[str, Any]) -> None:
    """Equal to the offline run where no command was late (module docstring); else close."""
    lift, ref = out["liftoff"], offline["liftoff"]
    if out["graph"]["late_commands"] == 0:
        assert {k: lift[k] for k in POSE_KEYS} == {k: ref[k] for k in POSE_KEYS}
        return
    assert lift["liftoff_s"] == pytest.approx(ref["liftoff_s"], abs=0.3), (lift, ref)
    assert lift["rise_time_5pct_s"] == pytest.approx(ref["rise_time_5pct_s"], abs=0.2)
    x, x_ref = lift["step_max_dev"]["x_mm"], ref["step_max_dev"]["x_mm"]
    assert x == pytest.approx(x_ref, rel=0.3), (lift["step_max_dev"], ref["step_max_dev"])


@retried_on_host_stall()
def test_the_real_time_run_lifts_the_rod_to_hover_and_takes_the_x_step(
    tmp_path: Path, offline: dict[str, Any]
) -> None:
    run = MsbsRun([_exe(), "run", *CASE, *HOLD, "--json"], tmp_path).finish()
    assert run.code == 0, run.err[-4000:]
    out = run.out
    assert "liftoff" in out, sorted(out)
    graph = out["graph"]
    print(
        f"real-time lift-off: late {graph['late_commands']}, plant {graph['plant_rate_hz']} Hz,"
        f" liftoff {out['liftoff']['liftoff_s']} s, x step {out['liftoff']['step_max_dev']}"
    )
    _check_held(out)
    _check_lift(out["liftoff"])
    _check_offline(out, offline)
