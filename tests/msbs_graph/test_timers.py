"""msbs_graph.timers: a Ticker of the process's loop when there is one, else a ROS timer."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.timer import Timer

from msbs.runtime.timing import Ticker
from msbs_graph.timers import periodic


def test_a_process_loop_gets_a_ticker_else_the_node_a_steady_ros_timer(
    make_node: Callable[..., Any], spin_until: Callable[..., bool]
) -> None:
    node = make_node("timers_part")
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    tickers: list[Ticker] = []
    ticker = periodic(node, tickers, 0.002, lambda: None, steady)
    assert isinstance(ticker, Ticker) and tickers == [ticker]
    assert ticker.period_ns == 2_000_000
    calls: list[int] = []
    timer = periodic(node, None, 0.01, lambda: calls.append(1), steady)
    assert isinstance(timer, Timer) and timer.clock is steady
    assert spin_until(lambda: len(calls) >= 2)
    timer.cancel()
    ticker.cancel()
    assert not ticker.active
