"""The math core: rig, model, laws, tuning, references, estimation, the sample-rate laws,
the loop check, metrics, limits and the model's integrator (no rclpy, no simulator)."""
