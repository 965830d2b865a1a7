"""Test definitions a rig engineer runs: sequences of steps, counted cycles, limit
detectors with actions, peak and valley capture (docs/tests.md).

- :mod:`.definition`: the test file (``test.yaml``), read and checked against the rig,
  the control rate and the soft limits, with errors that name the key and the rule;
- :mod:`.program`: the steps laid out in time, and the command (x_d and its first three
  derivatives) of any run of samples, with the step and the cycle count of each;
- :mod:`.detectors`: limit detectors on measured and derived signals, with persistence
  and an action;
- :mod:`.cycles`: what a run's position did per commanded cycle (its peak and valley
  against the command's), level crossings, and a rainflow count of the measured signal;
- :mod:`.run`: a test run offline through the compiled rig cycle's supervisor and law;
- :mod:`.player`: a test played sample by sample, as a node plays it, with hold, resume
  and stop.

No rclpy: the nodes adapt these.
"""
