"""Launch the Tensegrity QD graph in the real lab (full ROS 2 installs with launch_ros).

    ros2 launch tensegrity_bringup lab.launch.py [params:=/path/to/your/lab.yaml] [live_view:=false]

No simulated lab: the driver uses the machine's BlueZ, the bridge the QTM host of lab.yaml, every
node the wall clock. Mirrors config/lab_graph.yaml, which the `graph` executable runs where
`launch` is absent.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.conditions import IfCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = [
    ("tensegrity_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor"),
    ("tensegrity_qd", "trial_recorder"),
    ("tensegrity_live", "viz_publisher"),
]


def generate_launch_description() -> LaunchDescription:
    """The lab graph, one process per node; the launch ends when the planner exits."""
    default = os.path.join(get_package_share_directory("tensegrity_bringup"), "config", "lab.yaml")
    params = LaunchConfiguration("params")
    nodes = [
        Node(package=pkg, executable=exe, name=exe, output="screen", parameters=[params])
        for pkg, exe in NODES
    ]
    live = Node(package="tensegrity_live", executable="live_view", name="live_view",
                output="screen", parameters=[params],
                condition=IfCondition(LaunchConfiguration("live_view")))  # fmt: skip
    planner = Node(package="tensegrity_qd", executable="map_elites", name="map_elites",
                   output="screen", parameters=[params])  # fmt: skip
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=default),
        DeclareLaunchArgument("live_view", default_value="true"),
        *nodes, live, planner,
        RegisterEventHandler(
            OnProcessExit(target_action=planner, on_exit=[EmitEvent(event=Shutdown())])
        ),
    ])  # fmt: skip
