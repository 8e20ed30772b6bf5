"""Write an offline simulation as the bag a lockstep run records (the topics a bag
reader of identification or calibration takes), with rosbags' typestore."""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from pathlib import Path

import msbs_bag as bag
from msbs.loop.simulator import SimResult


def write_sim_bag(path: Path, values: Mapping[str, object], res: SimResult) -> Path:
    store = bag.typestore()
    t = store.types
    dt = float(values["control_period"])  # type: ignore[arg-type]

    def header(k: int) -> object:
        sec, ns = divmod(round(k * dt * 1e9), 1_000_000_000)
        return t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns), frame_id=""
        )

    def messages() -> Iterator[tuple[str, int, object]]:
        for k in range(len(res.t)):
            ns = round(k * dt * 1e9)
            h = header(k)
            yield (
                "/msbs/plant/state",
                ns,
                t["msbs_interfaces/msg/PlantState"](
                    header=h,
                    step=k,
                    position=res.x[k],
                    velocity=0.0,
                    current=res.current[k],
                    voltage=res.voltage[k - 1] if k else 0.0,
                    em_force=0.0,
                    disturbance=res.f_d[k],
                    in_gap=True,
                    current_limited=False,
                ),
            )
            yield (
                "/msbs/ccd/position",
                ns,
                t["msbs_interfaces/msg/PositionMeasurement"](
                    header=h, sample_index=k, position=res.y[k], valid=math.isfinite(res.y[k])
                ),
            )
            yield (
                "/msbs/coil/current",
                ns,
                t["msbs_interfaces/msg/CoilCurrent"](
                    header=h, sample_index=k, current=res.current_measured[k], valid=True
                ),
            )
            yield (
                "/msbs/controller/command",
                ns,
                t["msbs_interfaces/msg/CoilCommand"](
                    header=h,
                    sample_index=k,
                    voltage=res.voltage[k],
                    current_reference=0.0,
                    compensation=0.0,
                    saturated=False,
                    safe_output=False,
                    status=0,
                    target=float(values["target"]),
                    compensation_mode=0,
                ),
            )  # type: ignore[arg-type]

    bag.write_messages(path, messages(), store=store)
    return path
