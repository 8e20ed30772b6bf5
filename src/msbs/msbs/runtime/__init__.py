"""Real-time helpers of a loop process, pure (no rclpy), like ros2_control's realtime_tools.

- `realtime`: SCHED_FIFO, locked memory and cpu_dma_latency;
- `timing`: loop statistics, latency histograms, the steady ticker;
- `sample_index`: the real-time sample-index gate (duplicates, late samples, jumps, resyncs);
- `coil_guard`: the plant side's command watchdog, e-stop latch and bound writer, shared by
  plant_sim, the hardware bridge and the rig emulator;
- `stacks`: every thread's stack, for a process that must say where it hung.
"""

from msbs.runtime.sample_index import IndexGate
from msbs.runtime.timing import Latency, LoopStats, Ticker

__all__ = ["IndexGate", "Latency", "LoopStats", "Ticker"]
