# CANopen devices behind the can_bridge (and emulated by virtual_rig).
# Object addresses: "0xINDEX" or "0xINDEX.SUB" (hex). EDS files live beside this file.
valve:                        # servovalve amplifier, CiA 408
  node_id: 1
  eds: valve_cia408.eds
  rated_current: 0.010        # A at set-point 16384 (100 %)
  heartbeat_timeout_s: 0.3
  sdo:                        # written at activate, before NMT start
    "0x6042": 1               # device mode: set-point via bus
    "0x6043": 1               # control mode: spool position, open loop
    "0x1017": 100             # producer heartbeat [ms]
  rpdo:
    1: {cob_id: 0x201, transmission: 1, map: ["0x6040", "0x6300.1"]}   # applied at SYNC
  tpdo:
    1: {cob_id: 0x181, transmission: 1, map: ["0x6041", "0x6301.1"]}
io:                           # analogue input module, CiA 401
  node_id: 2
  eds: io_cia401.eds
  heartbeat_timeout_s: 0.3
  sdo:
    "0x1017": 100
  tpdo:
    1: {cob_id: 0x182, transmission: 1, map: ["0x6401.1", "0x6401.2", "0x6401.3"]}
  channels:                   # raw int16 -> SI: value = offset + scale * raw
    piston: {object: "0x6401.1", scale: 3.0519e-6, offset: 0.0, min: -0.1, max: 0.1}
    p_b: {object: "0x6401.2", scale: 762.96, offset: 0.0, min: 0.0, max: 25.0e+6}
    p_t: {object: "0x6401.3", scale: 762.96, offset: 0.0, min: 0.0, max: 25.0e+6}
