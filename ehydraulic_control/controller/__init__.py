"""The controller: its state machine, interlocks and settings (no rclpy)."""
