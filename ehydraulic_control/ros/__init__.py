"""The ROS nodes: thin adapters from messages and parameters to the layers below."""
