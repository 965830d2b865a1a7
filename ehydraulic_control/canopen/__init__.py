"""CANopen: the device file, the CiA codecs and the master of the rig's bus (no rclpy)."""
