"""The host witness and its retry rule (tests/host_witness.py): a stall is seen, a failure
during one is retried and named, a failure without one fails at once.

A stolen vCPU is made as the host makes it: the witness process stopped (SIGSTOP) for a
while and continued, so that its next wake-up comes that much late.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from conftest import child_processes
from host_witness import HostWitness, Unmade, retried_on_host_stall

STALL_S = 0.08


def _steal_a_cpu() -> None:
    """Stop one witness of this process for STALL_S, as a host taking its vCPU would."""
    pids = [p for p, cmd in child_processes(os.getpid()).items() if "host_witness.py" in cmd]
    assert pids, "no witness running"
    os.kill(pids[0], signal.SIGSTOP)
    time.sleep(STALL_S)  # the stall being made, not a wait for a condition
    os.kill(pids[0], signal.SIGCONT)


def test_a_stolen_cpu_is_reported_with_its_length() -> None:
    with HostWitness() as witness:
        assert not witness.stalls(20.0)
        _steal_a_cpu()
        (stall,) = witness.stalls(20.0)
        assert STALL_S * 1e3 - 5 <= stall.late_ms < STALL_S * 1e3 + 500
        assert "ms on CPU" in witness.describe()
    # Closed: nothing of it is left running.
    assert not [c for c in child_processes(os.getpid()).values() if "host_witness.py" in c]


def test_a_failure_with_a_quiet_host_fails_at_once(tmp_path: Path) -> None:
    calls = []

    @retried_on_host_stall(tries=3)
    def case(tmp_path: Path) -> None:
        calls.append(tmp_path)
        raise AssertionError("the software's own failure")

    with pytest.raises(AssertionError, match="attempt 1 of 3.*host witness"):
        case(tmp_path=tmp_path)
    assert len(calls) == 1


def test_a_failure_during_a_stall_is_retried_in_a_fresh_directory_and_named(
    tmp_path: Path,
) -> None:
    calls: list[Path] = []

    @retried_on_host_stall(tries=3)
    def case(tmp_path: Path) -> None:
        calls.append(tmp_path)
        if len(calls) == 1:
            _steal_a_cpu()
            raise AssertionError("failed while the host stalled")

    with pytest.warns(UserWarning, match="attempt 1 failed during a host stall.*ms on CPU"):
        case(tmp_path=tmp_path)
    assert calls == [tmp_path / "attempt-1", tmp_path / "attempt-2"]


def test_the_last_attempt_fails_naming_the_discarded_ones(tmp_path: Path) -> None:
    @retried_on_host_stall(tries=2)
    def case(tmp_path: Path) -> None:
        _steal_a_cpu()
        raise AssertionError("failed again")

    with (
        pytest.warns(UserWarning),
        pytest.raises(AssertionError, match=r"(?s)attempt 2 of 2.*discarded: attempt 1 failed"),
    ):
        case(tmp_path=tmp_path)


def test_an_unmade_attempt_is_retried_on_a_quiet_host_and_fails_if_all_are(
    tmp_path: Path,
) -> None:
    calls: list[Path] = []

    @retried_on_host_stall(tries=3)
    def case(tmp_path: Path) -> None:
        calls.append(tmp_path)
        if len(calls) == 1:
            raise Unmade("nothing forged landed")

    (tmp_path / "once").mkdir()
    (tmp_path / "never").mkdir()
    with pytest.warns(UserWarning, match="attempt 1 failed unmade.*nothing forged landed"):
        case(tmp_path=tmp_path / "once")
    assert len(calls) == 2

    @retried_on_host_stall(tries=2)
    def never(tmp_path: Path) -> None:
        raise Unmade("nothing forged landed")

    with (
        pytest.warns(UserWarning),
        pytest.raises(AssertionError, match=r"(?s)attempt 2 of 2.*discarded: attempt 1 failed unm"),
    ):
        never(tmp_path=tmp_path / "never")
