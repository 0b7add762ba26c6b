"""The demo for a full ROS 2 Jazzy install: plant, controller, fine motion, planner, recorder.

    ros2 launch cell_mapping_control cell_mapping_demo.launch.py tables_file:=/path/T.npz \
        [tasks_file:=...] [params_file:=...] [record:=run.mcap] [lockstep:=true]

Parameters come from ``params_file``: config/nodes.yaml (installed to
share/cell_mapping_control/config) by default; config/puma560_nodes.yaml with
config/puma560_tasks.yaml runs the PUMA 560 on its tables.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    share = get_package_share_directory("cell_mapping_control")
    params = LaunchConfiguration("params_file")
    tables = LaunchConfiguration("tables_file")
    tasks = LaunchConfiguration("tasks_file")
    lockstep = LaunchConfiguration("lockstep")

    def node(executable, *overrides):
        return Node(package="cell_mapping_control", executable=executable, name=executable,
                    parameters=[params, *overrides], output="screen")

    return LaunchDescription([
        DeclareLaunchArgument("tables_file", description="compiled table file (.npz)"),
        DeclareLaunchArgument("tasks_file",
                              default_value=os.path.join(share, "config", "tasks.yaml")),
        DeclareLaunchArgument("params_file",
                              default_value=os.path.join(share, "config", "nodes.yaml")),
        DeclareLaunchArgument("record", default_value="cell_mapping_run.mcap"),
        DeclareLaunchArgument("lockstep", default_value="true"),
        node("recorder", {"output": LaunchConfiguration("record")}),
        node("sim_plant", {"lockstep": lockstep, "wait_for_subscribers": 3}),
        node("cell_controller", {"tables_file": tables}),
        node("fine_motion", {"tables_file": tables}),
        node("task_planner", {"tasks_file": tasks}),
    ])
