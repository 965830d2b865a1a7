# As can_devices.yaml, with the piston position from a CiA 406 linear encoder
# (e.g. a magnetostrictive sensor on the cylinder) instead of an analogue input.
master: {node_id: 127, heartbeat_ms: 100, consumer_timeout_ms: 400}
valve:
  node_id: 1
  eds: valve_cia408.eds
  rated_current: 0.010
  setpoint_meaning: current
  full_scale: read
  hold_setpoint: 0
  fault_reaction: disable
  heartbeat_timeout_s: 0.3
  sdo: {"0x6042": 1, "0x6043": 1, "0x1017": 100}
  rpdo:
    1: {cob_id: 0x201, transmission: 1, map: ["0x6040", "0x6300.1"]}
  tpdo:
    1: {cob_id: 0x181, transmission: 1, map: ["0x6041", "0x6301.1"]}
io:
  node_id: 2
  eds: io_cia401.eds
  heartbeat_timeout_s: 0.3
  sdo: {"0x1017": 100}
  tpdo:
    2: {cob_id: 0x282, transmission: 1, map: ["0x6401.2", "0x6401.3"]}
  channels:                   # 4-20 mA as in can_devices.yaml
    p_b: {object: "0x6401.2", scale: 762.96273, offset: 0.0, min: 0.0, max: 25.0e+6,
          live: [-819, 32767]}
    p_t: {object: "0x6401.3", scale: 762.96273, offset: 0.0, min: 0.0, max: 25.0e+6,
          live: [-819, 32767]}
encoder:                      # CiA 406: position value 0x6004, int32, 1 µm per count
  node_id: 3
  eds: encoder_cia406.eds
  heartbeat_timeout_s: 0.3
  sdo: {"0x1017": 100}
  tpdo:
    1: {cob_id: 0x183, transmission: 1, map: ["0x6004"]}
  channels:                   # a digital position: no live range
    piston: {object: "0x6004", scale: 1.0e-6, offset: 0.0, min: -0.1, max: 0.1}
