"""Recording: MCAP I/O (no ROS) and the recorder and replay nodes (ROS)."""
