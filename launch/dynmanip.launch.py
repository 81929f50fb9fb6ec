"""Launch the dynmanip suite on a ROS 2 Jazzy install:

    ros2 launch dynmanip dynmanip.launch.py [params_file:=/path/to/nodes.yaml]

Three processes: ``planner``, ``executor`` and ``nsk_driver`` (the simulated NSK arm), each
with its section of the parameter file (default: the package's config/nodes.yaml, the file
the Python bring-up ``dynmanip bringup`` reads too).  Change a parameter on the command line
with e.g. ``ros2 param set /nsk_driver mu_true 1.2`` once they run.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("dynmanip"), "config",
                                  "nodes.yaml")
    params_file = LaunchConfiguration("params_file")
    nodes = [
        Node(package="dynmanip", executable=name, name=name, parameters=[params_file],
             output="screen", emulate_tty=True)
        for name in ("planner", "executor", "nsk_driver")
    ]
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS parameter file of the three nodes"),
        *nodes,
    ])
