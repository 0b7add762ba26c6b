"""Needs ROS (rclpy): QoS, topic names, parameters and the main idiom, shared by every node."""
