"""Isolation by default (issue 11, item 4): every `msbs run` claims a DDS domain of its
own unless ROS_DOMAIN_ID is set, so two graphs on one machine never see each other."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from msbs.loop.simulator import settings, simulate
from msbs_bringup import domain


def free_ids(n: int) -> tuple[int, ...]:
    """`n` ids of the pool whose ports nothing on this machine has bound right now."""
    busy = domain.bound_udp_ports()
    return tuple(d for d in domain.POOL if busy.isdisjoint(domain.ports_of(d)))[:n]


def test_two_claims_get_two_domains_and_a_release_frees_one(tmp_path: Path) -> None:
    env = {domain.LOCK_DIR_VAR: str(tmp_path)}  # locks of this test only
    pool = free_ids(2)
    first = domain.claim(env, pool=pool)
    second = domain.claim(env, pool=pool)
    try:
        assert {first.domain_id, second.domain_id} == set(pool)
        assert first.source == second.source == "private"
        assert first.lock == tmp_path / f"domain-{first.domain_id}.lock"
        with pytest.raises(domain.DomainError, match="every private DDS domain"):
            domain.claim(env, pool=pool)
        first.release()
        again = domain.claim(env, pool=pool)
        assert again.domain_id == first.domain_id
        again.release()
    finally:
        first.release()
        second.release()


def test_the_lock_dies_with_the_process_that_held_it(tmp_path: Path) -> None:
    env = {**os.environ, domain.LOCK_DIR_VAR: str(tmp_path)}
    env.pop(domain.DOMAIN_VAR, None)
    (one,) = free_ids(1)
    code = (
        "import time; from msbs_bringup import domain; "
        f"d = domain.claim(pool=({one},)); print(d.domain_id, flush=True); time.sleep(60)"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        env=env,
        text=True,
        start_new_session=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == str(one)
        with pytest.raises(domain.DomainError):
            domain.claim(env, pool=(one,))
    finally:
        holder.kill()  # SIGKILL: no clean-up runs, the kernel drops the flock
        holder.wait(timeout=30)
    with domain.claim(env, pool=(one,)) as d:
        assert d.domain_id == one


def test_a_domain_whose_ports_are_bound_is_skipped(tmp_path: Path) -> None:
    # Something on this machine that takes no lock (a hand-started node) uses domain a.
    a, b = free_ids(2)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind(("127.0.0.1", domain.ports_of(a)[11]))
        with domain.claim({domain.LOCK_DIR_VAR: str(tmp_path)}, pool=(a, b)) as d:
            assert d.domain_id == b
    finally:
        sock.close()


def test_the_users_domain_and_range_are_respected_and_bad_ones_refused() -> None:
    d = domain.claim({domain.DOMAIN_VAR: "7", domain.RANGE_VAR: "subnet"})
    assert (d.domain_id, d.source, d.discovery_range, d.lock) == (
        7,
        "ROS_DOMAIN_ID",
        "SUBNET",
        None,
    )
    assert "7 (from ROS_DOMAIN_ID), discovery SUBNET" == d.describe()
    for env, text in (
        ({domain.DOMAIN_VAR: "seven"}, "not an integer"),
        ({domain.DOMAIN_VAR: "300"}, "out of range"),
        ({domain.RANGE_VAR: "LAN"}, "is unknown"),
    ):
        with pytest.raises(domain.DomainError, match=text):
            domain.claim(env)


def _run_env() -> dict[str, str]:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    env.pop(domain.DOMAIN_VAR, None)  # as a user's plain shell: no domain chosen
    env.pop(domain.RANGE_VAR, None)
    return env


@pytest.mark.slow
def test_two_lockstep_runs_started_together_both_equal_the_simulator() -> None:
    # On main both used domain 0 and took each other's messages: one stalled at step 1,
    # the other stopped at step 48 of 1000 and still exited 0.
    duration = 1.1  # the metrics start at 1 s
    argv = [
        sys.executable,
        "-m",
        "msbs_bringup.cli",
        "run",
        "--json",
        "--lockstep",
        "--scenario",
        "square",
        "--controller",
        "dfcf",
        "--duration",
        str(duration),
    ]
    procs = [
        subprocess.Popen(
            argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_run_env(),
            start_new_session=True,
        )
        for _ in range(2)
    ]
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=400)
            out.append((p.returncode, stdout, stderr))
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, 9)
                p.wait()
    sim = simulate(settings("paper-sim", "square", "dfcf"), duration).metrics()
    summaries = []
    for code, stdout, stderr in out:
        assert code == 0, stderr[-3000:]
        s = json.loads(stdout)
        summaries.append(s)
        assert s["complete"] and s["steps"] == round(duration / 0.0005)
        for key in ("swing_mm", "max_dev_mm", "rms_dev_mm", "estimate_error_rms_N"):
            assert s[key] == pytest.approx(sim[key], rel=1e-9), key
        assert s["ros_domain_source"] == "private" and s["discovery_range"] == "LOCALHOST"
        assert f"DDS domain {s['ros_domain_id']} (private" in stderr
    assert summaries[0]["ros_domain_id"] != summaries[1]["ros_domain_id"]


@pytest.mark.slow
def test_a_run_uses_and_prints_the_users_domain(ros_domain_id: int) -> None:
    env = {**_run_env(), domain.DOMAIN_VAR: str(ros_domain_id)}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "msbs_bringup.cli",
            "run",
            "--lockstep",
            "--compose",
            "all",
            "--duration",
            "0.05",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"DDS domain {ros_domain_id} (from ROS_DOMAIN_ID), discovery LOCALHOST" in proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if "ros_domain_id" in ln)
    assert line.split(":")[1].strip() == str(ros_domain_id), line
