# A road-load replay: a measured history (here a synthetic one: band-limited noise of
# 0.3-6 Hz, 60 s at 200 Hz, its ends tapered to rest) replayed three times, resampled to
# the control rate by a quintic spline through its samples.
#   ehydraulic simulate --test config/tests/road_load.yaml --out-dir runs/road
test:
  name: road load
  safe_level: 0.0
  taper_time: 1.0
  detectors:
    - {name: tracking, signal: position, error: 0.0015, persistence: 0.02, action: stop}
  acquisition:
    level_crossings: [-0.003, 0.003]
  steps:
    - repeat:
        count: 3
        steps:
          - time_history: {file: road_load.csv, rate_hz: 200}
          - dwell: {time: 0.5}
