"""Launch the Tensegrity QD graph in the real lab (full ROS 2 installs with launch_ros).

    ros2 launch tensegrity_bringup lab.launch.py [params:=/path/to/your/lab.yaml] [live_view:=false]
        [live_view_port:=8765] [n_shared:=N] [n_arm:=N] [protocol:=P] [emitter:=E]
        [emitter_options:=JSON] [seed:=S] [duration:=S] [cooldown:=S] [results:=DIR]
        [experiment_id:=NAME]

No simulated lab: the driver uses the machine's BlueZ, the bridge the QTM host of lab.yaml, every
node the wall clock. The planner's arguments (`demo`'s flags; empty = as in the params file)
are checked with the planner's own checks before any node starts. The graph ends as `demo`'s
does: the planner first (a drive cancelled, the trial recorded aborted), then every other node
(the driver confirms each motor at 0, the recorder closes its bag) (tensegrity_bringup.launch_graph).
Mirrors config/lab_graph.yaml, which the `graph` executable runs where `launch` is absent.
"""

import os

import yaml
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
    planner_overrides,
)

NODES = [
    ("tensegrity_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor"),
    ("tensegrity_qd", "trial_recorder"),
    ("tensegrity_live", "viz_publisher"),
]
PLANNER = {  # launch argument -> (planner parameter, check); empty: the params file's value
    "protocol": ("protocol", str),
    "n_shared": ("n_shared", demo.positive_int),
    "n_arm": ("n_arm", demo.positive_int),
    "emitter": ("emitter", str),
    "emitter_options": ("emitter_options", str),
    "seed": ("seed", demo.seed_value),
    "duration": ("duration", demo.trial_duration),
    "cooldown": ("cooldown", demo.non_negative("cooldown")),
    "results": ("results_dir", lambda t: os.path.abspath(os.path.expanduser(t))),
    "experiment_id": ("experiment_id", demo.experiment_id),
}


def graph(context: LaunchContext) -> list:
    """The lab's nodes with the checked arguments (an invalid one raises before any starts)."""
    params = os.path.abspath(os.path.expanduser(argument(context, "params")))
    if not os.path.isfile(params):
        raise LaunchArgumentError(f"params:={argument(context, 'params')!r}: no such file")
    try:
        with open(params) as handle:
            given = yaml.safe_load(handle) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise LaunchArgumentError(f"params:={params!r}: not a params file ({exc})") from None
    live_view = checked("live_view", argument(context, "live_view"), boolean)
    live_port = argument(context, "live_view_port")
    overrides = {param: checked(name, argument(context, name), check)
                 for name, (param, check) in PLANNER.items() if argument(context, name)}  # fmt: skip
    file_values = dict(given.get("map_elites", {}).get("ros__parameters", {}))
    planner_overrides({**{k: v for k, v in file_values.items() if k in
                          ("protocol", "n_shared", "n_arm", "emitter", "emitter_options", "seed",
                           "duration", "cooldown", "n_sets", "repeats", "durations")},
                       **{k: v for k, v in overrides.items()
                          if k not in ("results_dir", "experiment_id")}})  # fmt: skip

    def node(package: str, executable: str, extra: dict | None = None) -> Node:
        return Node(package=package, executable=executable, name=executable, output="screen",
                    parameters=[params, *([extra] if extra else [])],
                    sigterm_timeout="20")  # fmt: skip

    peers = [node(pkg, exe) for pkg, exe in NODES]
    if live_view:
        port = {"port": checked("live_view_port", live_port, demo.port_number)} if live_port else None
        peers.append(node("tensegrity_live", "live_view", port))
    planner = node("tensegrity_qd", "map_elites", overrides or None)
    return [*peers, planner, *ordered_end(planner, peers)]


def generate_launch_description() -> LaunchDescription:
    """The lab graph, one process per node; the launch ends when the planner is done."""
    default = os.path.join(get_package_share_directory("tensegrity_bringup"), "config", "lab.yaml")
    planner_args = [DeclareLaunchArgument(name, default_value="",
                                          description=f"map_elites {param} (empty: the params file's)")
                    for name, (param, _check) in PLANNER.items()]  # fmt: skip
    return LaunchDescription([
        DeclareLaunchArgument("params", default_value=default, description="the lab's params file"),
        DeclareLaunchArgument("live_view", default_value="true", description="start live_view"),
        DeclareLaunchArgument("live_view_port", default_value="", description="live_view port (empty: the params file's)"),
        *planner_args,
        OpaqueFunction(function=graph),
    ])  # fmt: skip
