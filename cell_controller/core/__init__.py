"""Online, no ROS: the controller, supervisor, fine-motion law, handoff and joint I/O cores."""
