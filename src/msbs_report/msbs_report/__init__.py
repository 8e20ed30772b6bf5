"""msbs_report: what reads a run (a bag, a simulation, a run's summary) and says what
happened. No rclpy, no ROS messages: bags are read through msbs_bag.

- `report`: a run as numpy columns (`Run`, `load_run`, `from_sim`), its metrics and the
  verdict from what the bag holds (`bag_verdict`);
- `verdict`: the truth at the end of a run (`judge`, the exit codes, `VERDICT_PARAMS`);
- `run_summary`: what `msbs run` prints at the end of a run;
- `plots`: the paper's figures of a run (matplotlib, imported only when drawing);
- `replay`: a bag's sensor samples through the estimator and controller cores again
  (other settings on recorded data: `msbs replay`), compared with what was recorded;
- `choices`: what each scenario and controller name means, for help texts and the
  one-line "what ran" header.

Layer (docs/architecture.md): the standard library, numpy, scipy, yaml, matplotlib,
msbs and msbs_bag; imported by msbs_bringup only, never by a lower layer.
"""

__all__: list[str] = []
