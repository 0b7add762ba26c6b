"""Online, ROS nodes: thin adapters from messages to the cores in :mod:`cell_controller.core`."""
