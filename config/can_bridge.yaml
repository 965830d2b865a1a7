# can_bridge parameters (ros2 run ehydraulic_control can_bridge --ros-args
# --params-file config/can_bridge.yaml). On a rig: socketcan on can0, set up with
#   ip link set can0 type can bitrate 1000000 && ip link set can0 up
can_bridge:
  ros__parameters:
    interface: socketcan         # udp_multicast / virtual without hardware
    channel: can0
    bitrate: 1000000             # for interfaces that take one (socketcan: ip link)
    device_file: ""              # empty: the packaged config/can_devices.yaml
    control_rate_hz: 1000.0      # SYNC rate
    command_timeout_s: 0.1       # no command: set-point 0 and HOLD
    sync_mode: periodic          # lockstep only with a simulated rig (virtual_rig)
    lockstep_timeout_s: 0.5      # lockstep: longest wait for the answering command
    lockstep_min_subscribers: 1  # lockstep: joint_states subscribers before the first SYNC
    sdo_timeout_s: 0.5           # SDO answers at configure (identity) and activate
    state_timeout_s: 0.5         # longest wait for the valve to confirm a requested state
    autostart: false             # true: configure + activate without a lifecycle manager
