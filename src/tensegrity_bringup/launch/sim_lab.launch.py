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

    def node(package: str, executable: str, *overrides: dict, **kw: object) -> Node:
        return Node(package=package, executable=executable, name=executable, output="screen",
                    parameters=[params, *overrides], **kw)  # fmt: skip

    planner = node("tensegrity_qd", "map_elites", {
        "protocol": LaunchConfiguration("protocol"),
        "n_shared": LaunchConfiguration("n_shared"),
        "n_arm": LaunchConfiguration("n_arm"),
    })  # fmt: skip
    return LaunchDescription(
        [
            DeclareLaunchArgument("protocol", default_value="paper"),
            DeclareLaunchArgument("n_shared", default_value="100"),
            DeclareLaunchArgument("n_arm", default_value="400"),
            DeclareLaunchArgument("live_view", default_value="true"),
            node("tensegrity_sim", "sim_lab"),
            node("tensegrity_driver", "motor_driver", additional_env={"DBUS_SYSTEM_BUS_ADDRESS": bus}),
            node("mocap_bridge", "qtm_bridge"),
            node("tensegrity_qd", "behavior_descriptor"),
            node("tensegrity_qd", "trial_recorder"),
            node("tensegrity_live", "viz_publisher"),
            node("tensegrity_live", "live_view", condition=IfCondition(LaunchConfiguration("live_view"))),
            planner,
            RegisterEventHandler(
                OnProcessExit(target_action=planner, on_exit=[EmitEvent(event=Shutdown())])
            ),
        ]
    )
