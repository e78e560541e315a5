"""Replay trial bags into a live behavior descriptor (full ROS 2 installs with launch_ros).

    ros2 launch tensegrity_bringup replay.launch.py bags:=EXPERIMENT_OR_BAG [rate:=1.0]
        [trials:=3,5-7] [hold:=false] [viz:=false]

`replay` publishes the recorded messages on their original topics with their original timing
and /clock from the bags' log times; `behavior_descriptor` runs on that clock (use_sim_time), so
`ros2 service call /behavior/compute tensegrity_msgs/srv/ComputeBehavior "{start: ..., end: ...}"`
with a trial's motors_on / motors_off measures it again from the replayed stream (the recorded
TrialRecord is replayed on /qd/trial too). The replay waits until the descriptor subscribes.
With hold:=false the launch ends after the last message (replay first, then the descriptor);
hold:=true keeps the descriptor up for queries until Ctrl-C. viz:=true adds viz_publisher.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

from tensegrity_bringup import demo
from tensegrity_bringup.launch_graph import (
    LaunchArgumentError,
    argument,
    boolean,
    checked,
    ordered_end,
)


def graph(context: LaunchContext) -> list:
    """The replay and the descriptor (an invalid argument raises before either starts)."""
    bags = os.path.abspath(os.path.expanduser(argument(context, "bags")))
    if not argument(context, "bags") or not os.path.exists(bags):
        raise LaunchArgumentError(f"bags:={argument(context, 'bags')!r}: no such bag, experiment or folder")
    rate = checked("rate", argument(context, "rate"), demo.non_negative("rate"))
    if rate <= 0:
        raise LaunchArgumentError(f"rate:={rate:g}: must be > 0")
    hold = checked("hold", argument(context, "hold"), boolean)
    viz = checked("viz", argument(context, "viz"), boolean)
    share = get_package_share_directory("tensegrity_qd")
    descriptor = Node(package="tensegrity_qd", executable="behavior_descriptor",
                      name="behavior_descriptor", output="screen", sigterm_timeout="20",
                      parameters=[os.path.join(share, "config", "behavior_descriptor.yaml"),
                                  {"use_sim_time": True}])  # fmt: skip
    args = [bags, "--rate", f"{rate:g}", "--wait-for-subscribers", "1", "--wait-topic",
            "/mocap/rigid_bodies"]  # fmt: skip
    if argument(context, "trials"):
        args += ["--trials", argument(context, "trials")]
    replay = Node(package="tensegrity_qd", executable="replay", name="replay", output="screen",
                  arguments=args, sigterm_timeout="20",
                  parameters=[os.path.join(share, "config", "replay.yaml")])  # fmt: skip
    peers = [descriptor]
    if viz:
        peers.append(Node(package="tensegrity_live", executable="viz_publisher",
                          name="viz_publisher", output="screen", sigterm_timeout="20",
                          parameters=[{"use_sim_time": True}]))  # fmt: skip
    return [*peers, replay, *([] if hold else ordered_end(replay, peers))]


def generate_launch_description() -> LaunchDescription:
    """Replay + live descriptor, one process each."""
    return LaunchDescription([
        DeclareLaunchArgument("bags", default_value="", description="a trial bag, an experiment folder or a bags/ folder"),
        DeclareLaunchArgument("rate", default_value="1.0", description="playback rate factor"),
        DeclareLaunchArgument("trials", default_value="", description="trial ids of an experiment, e.g. 3,5-7 (empty: all)"),
        DeclareLaunchArgument("hold", default_value="false", description="keep the descriptor up after the replay (until Ctrl-C)"),
        DeclareLaunchArgument("viz", default_value="false", description="also start viz_publisher"),
        OpaqueFunction(function=graph),
    ])  # fmt: skip
