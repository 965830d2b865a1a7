"""The simulator's ROS nodes: plant_sim and virtual_rig."""
