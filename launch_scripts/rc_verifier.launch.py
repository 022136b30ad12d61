"""Launch the rc_verifier node with its parameter file (``ros2 launch rc_verifier rc_verifier.launch.py``).

Arguments: ``params_file`` (default: the installed share/rc_verifier/config/rc_verifier.params.yaml),
``log_dir`` (MCAP run log directory, '' = none) and ``namespace``. The launch packages are not on
PyPI, so this file is only parsed by the tests here; it runs where ROS 2 is installed normally.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """The node, its YAML parameters, and a log_dir override that wins over the file."""
    default_params = os.path.join(get_package_share_directory("rc_verifier"), "config", "rc_verifier.params.yaml")
    return LaunchDescription(
        [
            DeclareLaunchArgument("params_file", default_value=default_params, description="node parameters (YAML)"),
            DeclareLaunchArgument("log_dir", default_value="mcap_logs", description="MCAP run log directory; '' = no log"),
            DeclareLaunchArgument("namespace", default_value="", description="namespace of the node"),
            Node(
                package="rc_verifier",
                executable="node",
                name="rc_verifier",
                namespace=LaunchConfiguration("namespace"),
                parameters=[LaunchConfiguration("params_file"), {"log_dir": LaunchConfiguration("log_dir")}],
                output="screen",
                emulate_tty=True,
            ),
        ]
    )
