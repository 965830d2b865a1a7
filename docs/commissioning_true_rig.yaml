# A rig that is not the packaged one, for rehearsing commissioning on plant_sim
# (README, Commissioning): ehydraulic_sim.commissioning.draw_rig(default_rig(), 11).
# Its valve: 288.6 Hz, damping 0.749; not rig parameters
# (plant_sim's plant.valve_bandwidth_hz / plant.valve_damping).
/**:
  ros__parameters:
    rig:
      m_p: 11.12
      A_b: 0.00196
      A_t: 0.00135
      stroke: 0.075
      V_b0: 0.0002
      V_t0: 0.00015
      beta_e: 814285101.3845998
      p_S: 21000000.0
      p_R: 300000.0
      C_v1: 3.399017892918556e-05
      C_v2: 3.5380377663677665e-05
      C_v3: 2.7590170513858443e-05
      C_v4: 2.92117947502534e-05
      i_rated: 0.01
      i_v_off: 0.0
      C_L: 5.0e-13
      F_c: 134.25688183682956
      F_s: 134.25688183682956
      v_s: 0.005
      sigma: 351.9095797597191
      v_eps: 0.001
      g: 9.81
      F_L: 0.0
