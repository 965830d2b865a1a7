# A sine sweep for a frequency response: 1 to 40 Hz over 60 s, log spaced, about a mean
# reached by a ramp, with a dwell before and after.
#   ehydraulic simulate --test config/tests/sine_sweep.yaml
test:
  name: sine sweep
  detectors:
    - {name: tracking, signal: tracking_error, band: [-0.003, 0.003], persistence: 0.01,
       action: stop}
  steps:
    - ramp: {to: 0.005, rate: 0.005}
    - dwell: {time: 1.0}
    - sweep: {amplitude: 0.001, f_start: 1.0, f_end: 40.0, time: 60.0, spacing: log}
    - dwell: {time: 1.0}
    - ramp: {to: 0.0, rate: 0.005}
