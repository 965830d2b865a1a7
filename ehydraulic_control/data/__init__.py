"""Runs as data: MCAP bags and their analysis (no rclpy)."""
