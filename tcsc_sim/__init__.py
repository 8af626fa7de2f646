"""tcsc_sim: grid models, network, events and the simulator step API (no ROS)."""
