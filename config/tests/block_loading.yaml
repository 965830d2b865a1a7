# A block-loading fatigue test: blocks of constant-amplitude sine cycles at two levels,
# repeated, each block ramped in and out, the count kept across blocks.
#   ehydraulic test check config/tests/block_loading.yaml --plot block.png
#   ehydraulic simulate --test config/tests/block_loading.yaml
# Levels in metres, as every file of the package (docs/tests.md).
test:
  name: block loading
  safe_level: 0.0          # where a stop tapers to [m]
  taper_time: 0.5          # [s]
  detectors:
    # the test's own tracking bound, stricter than the supervisor's 5 mm interlock:
    # a stop tapers the command instead of tripping the valve off
    - {name: tracking, signal: tracking_error, band: [-0.002, 0.002], persistence: 0.01,
       action: stop}
    - {name: chamber pressure, signal: pressure_b, max: 20.0e+6, persistence: 0.005,
       action: stop}
  acquisition:
    level_crossings: [0.0]
    full_cycles: {per_decade: 4}   # cycles 1, 2, 3, 6, 10, 18, 32, 56, 100, ... in full
  steps:
    - ramp: {to: 0.002, time: 1.0}
    - repeat:
        count: 10
        steps:
          - name: low block
            cyclic: {waveform: sine, amplitude: 0.004, frequency: 5.0, count: 200,
                     ramp_in: 3, ramp_out: 3}
          - name: high block
            cyclic: {waveform: sine, amplitude: 0.008, frequency: 4.0, count: 50,
                     ramp_in: 3, ramp_out: 3}
            detectors:
              - {name: high peak, signal: position, max: 0.0105, action: hold}
    - ramp: {to: 0.0, time: 1.0}
