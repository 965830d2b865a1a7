# Controller node parameters (ros2 run ehydraulic_control controller --ros-args
# --params-file config/controller.yaml). SI units.
# The quick start and the rig start on the PID: it holds at 0..5 samples of delay, which
# a loop on topics passes through, while the paper's laws hold only at the delay they
# predict (docs/tuning.md#the-loops-delay-measured-and-jitter). Commission, then switch:
# ros2 param set /controller structure io_linearizing.
# Not stated here, so computed for the rig the node loads (rig_file): the cascade gains
# k_o, k_p, k_v (all poles at -250 rad/s for its m_p by the paper's rule (36); on the
# packaged rig 250, 695000, 5560: ehydraulic tune --pole 250 --mass 11.12) and the PID's
# feedforward pid.ff = 1/K_q (0.0179 A s/m there). Set them here to hold them.
controller:
  ros__parameters:
    structure: pid                 # io_linearizing | cascade | pid
    gains_source: cascade          # cascade: k_o, k_p, k_v -> k1..k3 by (35)
    sign_rule: exact
    derivative: analytic           # cascade only: analytic | numerical
    cutoff_hz: 200.0
    control_rate_hz: 1000.0
    # on topics in real time: the whole process at SCHED_FIFO 40, as plant_sim is started
    # in the quick start (0 = the ordinary policy, the node's default; refused without
    # CAP_SYS_NICE or an rtprio limit, said, and it runs on): docs/nodes.md
    fifo_priority: 40
    # v_p when the position message has no velocity: difference (filtered, cutoff) or
    # observer (model acceleration from the pressures, corrected by the position)
    velocity_estimator: difference
    velocity_cutoff_hz: 200.0
    velocity_observer_hz: 200.0
    # sample-rate additions (all off = the paper's continuous laws); see docs/tuning.md
    # the loop's transport delay the predictor covers: 1 on a realtime plant_sim and a CAN
    # rig (a command takes the valve at the next period boundary); the controller measures
    # the delay it has and refuses ~/start when this does not cover it (docs/nodes.md)
    delay_samples: 1
    # the predictor follows the delay it measures (35 of the last 50 reports), within 1..4
    # samples where the gain check passes: a delay that grows for good on topics is
    # followed, not tripped on (docs/tuning.md); the PID has no predictor to move
    delay_follow: true
    sampled_force_loop: false      # force loop solved over the hold interval
    k_i: 0.0                       # integral gain, outer loop [N/(m s)]
    friction_slope_max: 0.0        # bound on dF_f/dv in the feedforward; 0 = none
    # the valve-aware force loop (docs/tuning.md): nominal valve, horizon, rate penalty
    valve_bandwidth_hz: 0.0        # 0 = ideal valve (the paper)
    valve_damping: 0.7
    horizon: 0                     # samples; 0 = the one-step force loop
    horizon_moves: 4
    rate_penalty: 0.0
    horizon_integrator: rk4
    pid.p: 3.0
    pid.i: 30.0
    pid.d: 0.0
    reference.type: tanh_step
    reference.amplitude: 0.01
    reference.start_time: 0.1
    reference.rise_time: 0.05
    limits.position_min: -0.07
    limits.position_max: 0.07
    limits.pressure_max: 23.0e+6
    limits.tracking_error_max: 0.005
    limits.stale_periods: 20
