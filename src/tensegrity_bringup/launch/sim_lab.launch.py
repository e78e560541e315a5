"""Launch the simulated lab and the whole Tensegrity QD graph (full ROS 2 installs with launch_ros).

    ros2 launch tensegrity_bringup sim_lab.launch.py [protocol:=paper] [n_shared:=100] [n_arm:=400]
        [live_view:=false]

Mirrors config/sim_graph.yaml, which the `graph` executable runs where `launch` is absent.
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


def generate_launch_description() -> LaunchDescription:
    """The graph (live_view unless live_view:=false), one process per node."""
    params = os.path.join(
        get_package_share_directory("tensegrity_bringup"), "config", "sim_lab.yaml"
    )
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    bus = f"unix:path=/tmp/tensegrity_qd_sim/domain{domain}/system_bus_socket"
    planner = Node(
        package="tensegrity_qd",
        executable="map_elites",
        name="map_elites",
        output="screen",
        parameters=[
            params,
            {
                "protocol": LaunchConfiguration("protocol"),
                "n_shared": LaunchConfiguration("n_shared"),
                "n_arm": LaunchConfiguration("n_arm"),
            },
        ],
    )
    return LaunchDescription(
        [
            DeclareLaunchArgument("protocol", default_value="paper"),
            DeclareLaunchArgument("n_shared", default_value="100"),
            DeclareLaunchArgument("n_arm", default_value="400"),
            DeclareLaunchArgument("live_view", default_value="true"),
            Node(
                package="tensegrity_sim",
                executable="sim_lab",
                name="sim_lab",
                output="screen",
                parameters=[params],
            ),
            Node(
                package="tensegrity_driver",
                executable="motor_driver",
                name="motor_driver",
                output="screen",
                parameters=[params],
                additional_env={"DBUS_SYSTEM_BUS_ADDRESS": bus},
            ),
            Node(
                package="mocap_bridge",
                executable="qtm_bridge",
                name="qtm_bridge",
                output="screen",
                parameters=[params],
            ),
            Node(
                package="tensegrity_qd",
                executable="behavior_descriptor",
                name="behavior_descriptor",
                output="screen",
                parameters=[params],
            ),
            Node(
                package="tensegrity_qd",
                executable="trial_recorder",
                name="trial_recorder",
                output="screen",
                parameters=[params],
            ),
            Node(
                package="tensegrity_live",
                executable="viz_publisher",
                name="viz_publisher",
                output="screen",
                parameters=[params],
            ),
            Node(
                package="tensegrity_live",
                executable="live_view",
                name="live_view",
                output="screen",
                parameters=[params],
                condition=IfCondition(LaunchConfiguration("live_view")),
            ),
            planner,
            RegisterEventHandler(
                OnProcessExit(target_action=planner, on_exit=[EmitEvent(event=Shutdown())])
            ),
        ]
    )
