# CANopen devices behind the can_bridge (and emulated by virtual_rig); docs/can.md.
# Object addresses: "0xINDEX" or "0xINDEX.SUB" (hex). EDS files live beside this file:
# these are the simulated devices' own; on a rig, point each eds at the vendor's file.
master:                       # the can_bridge on the bus
  node_id: 127
  heartbeat_ms: 100           # the bridge's heartbeat (0x700 + node_id)
  consumer_timeout_ms: 400    # written to each device's 0x1016.1: no bridge heartbeat
                              # this long → the device's fault reaction
valve:                        # servovalve amplifier, CiA 408
  node_id: 1
  eds: valve_cia408.eds
  # identity: {device_type: 0x00000198, vendor_id: 0x..., product_code: 0x...}
  #   checked at configure; without it, the EDS defaults are expected
  rated_current: 0.010        # A at 100 % of the set-point
  setpoint_meaning: current   # 100 % of 0x6300 is the rated current (or spool_stroke)
  full_scale: read            # counts at 100 %: read 0x6311.1 at activate, or a number
  hold_setpoint: 0            # 0x6314.1 [counts]: HOLD and FAULT_HOLD regulate to it
  fault_reaction: disable     # the amplifier's setting: FAULT_DISABLED (or hold: FAULT_HOLD)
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
  tpdo:                       # CiA 401: analogue inputs on TPDO2 (0x280 + node id)
    2: {cob_id: 0x282, transmission: 1, map: ["0x6401.1", "0x6401.2", "0x6401.3"]}
  channels:
    # 4-20 mA transmitters; the module reads 4 mA as 0 and 20 mA as 32767 (2048 counts
    # per mA). live: the counts of a connected line, 3.6 mA (-819) up: a broken line
    # reads 0 mA (-8192). value = offset + scale * raw
    piston: {object: "0x6401.1", scale: 6.1037018e-6, offset: -0.1, min: -0.1, max: 0.1,
             live: [-819, 32767]}
    p_b: {object: "0x6401.2", scale: 762.96273, offset: 0.0, min: 0.0, max: 25.0e+6,
          live: [-819, 32767]}
    p_t: {object: "0x6401.3", scale: 762.96273, offset: 0.0, min: 0.0, max: 25.0e+6,
          live: [-819, 32767]}
