"""Launch the simulated lab and the whole Tensegrity QD graph (full ROS 2 installs with launch_ros).

    ros2 launch tensegrity_bringup sim_lab.launch.py [n_shared:=10] [n_arm:=20] [protocol:=paper]
        [emitter:=gaussian] [emitter_options:='{}'] [seed:=0] [rtf:=0] [mocap_divisor:=auto]
        [duration:=10] [cooldown:=2] [results:=results] [experiment_id:=NAME]
        [live_view:=true] [live_view_port:=8765] [qtm_port:=22223] [params_file:=EXTRA.yaml]
        [robots:=1] [mocap_bridge:=shared]

The launch arguments are `demo`'s flags (`ros2 launch tensegrity_bringup sim_lab.launch.py
--show-args`); every one is checked, with the planner's own checks, before any node starts (a bad
one: its error, nothing started, exit 1). The graph ends as `demo`'s does: when the planner is
done (or any node dies, or on SIGINT) the planner stops first, then every other node (motors
confirmed at 0, bag closed), the lab last (tensegrity_bringup.launch_graph). Mirrors
config/sim_graph.yaml, which the `graph` and `demo` executables run where `launch` is absent.
`robots:=N` (N > 1, `demo --robots N`): one sim_lab hosting N robots, each robot's driver,
bridge, descriptor and recorder under `/robot_i` (`tensegrity_bringup.fleet_graph`), the planner
over all of them; one robot's node exiting does not end the graph. `mocap_bridge:=shared` (the
default for a fleet): one `qtm_bridge` at the root for every robot (one QTM connection, each
robot's bodies under `/robot_i`; its exit ends the graph); `per_robot`: one per robot.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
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

ARGUMENTS = [  # name, default, description (demo's flag)
    ("protocol", "paper", "paper | map_elites | random | repeatability"),
    ("n_shared", "10", "shared random trials (the paper: 100)"),
    ("n_arm", "20", "trials per arm (the paper: 400)"),
    ("emitter", "gaussian", "emitter of the MAP-Elites arm (gaussian, iso_line, curiosity, surrogate, bop_elites)"),
    ("emitter_options", "{}", "JSON keyword options of the emitter, e.g. '{\"sigma\": 10}'"),
    ("n_sets", "4", "repeatability: parameter sets"),
    ("repeats", "4", "repeatability: repeats per set and length"),
    ("durations", "5,10,15", "repeatability: trial lengths, s"),
    ("seed", "0", "experiment and simulator seed"),
    ("rtf", "0", "simulated real-time factor (0 = as fast as the graph keeps up)"),
    ("mocap_divisor", "auto", "stream every n-th QTM frame (auto: 30 when accelerated, 1 at rtf 1)"),
    ("duration", "10", "motor run time per trial, s"),
    ("cooldown", "2", "cooldown between trials, s"),
    ("results", "results", "results folder"),
    ("experiment_id", "", "name an experiment, or resume one (empty: a new id)"),
    ("live_view", "true", "start live_view (the Foxglove WebSocket server)"),
    ("live_view_port", "8765", "live_view port on 127.0.0.1"),
    ("qtm_port", "22223", "port of the simulated QTM RT server on 127.0.0.1"),
    ("params_file", "", "an extra params file over config/sim_lab.yaml (any node's parameters)"),
    ("robots", "1", "simulated robots exploring one archive (robot_1..robot_N; 1: today's graph)"),
    ("mocap_bridge", "shared", "robots > 1: one qtm_bridge for every robot (shared) or one each (per_robot)"),
]  # fmt: skip
STOP_TIMEOUT = {"map_elites": "20", "sim_lab": "40"}  # s before SIGTERM (others: 20)


def graph(context: LaunchContext) -> list:
    """The nodes with the checked arguments (an invalid one raises before any node starts)."""
    arg = {name: argument(context, name) for name, _default, _help in ARGUMENTS}
    rtf = checked("rtf", arg["rtf"], demo.non_negative("rtf"))
    divisor = None if arg["mocap_divisor"] == "auto" else checked(
        "mocap_divisor", arg["mocap_divisor"], demo.positive_int)  # fmt: skip
    live_view = checked("live_view", arg["live_view"], boolean)
    qtm_port = checked("qtm_port", arg["qtm_port"], demo.port_number)
    live_port = checked("live_view_port", arg["live_view_port"], demo.port_number)
    if arg["experiment_id"]:
        checked("experiment_id", arg["experiment_id"], demo.experiment_id)
    planner = {
        "protocol": arg["protocol"],
        "n_shared": checked("n_shared", arg["n_shared"], demo.positive_int),
        "n_arm": checked("n_arm", arg["n_arm"], demo.positive_int),
        "emitter": arg["emitter"], "emitter_options": arg["emitter_options"],
        "seed": checked("seed", arg["seed"], demo.seed_value),
        "duration": checked("duration", arg["duration"], demo.trial_duration),
        "cooldown": checked("cooldown", arg["cooldown"], demo.non_negative("cooldown")),
        "results_dir": os.path.abspath(os.path.expanduser(arg["results"])),
        "experiment_id": arg["experiment_id"],
    }  # fmt: skip
    if planner["protocol"] == "repeatability":
        planner["n_sets"] = checked("n_sets", arg["n_sets"], demo.positive_int)
        planner["repeats"] = checked("repeats", arg["repeats"], demo.positive_int)
        planner["durations"] = checked("durations", arg["durations"], demo.durations_list)
    planner = planner_overrides(planner)
    base = os.path.join(get_package_share_directory("tensegrity_bringup"), "config", "sim_lab.yaml")
    extra = [os.path.abspath(os.path.expanduser(arg["params_file"]))] if arg["params_file"] else []
    if extra and not os.path.isfile(extra[0]):
        raise LaunchArgumentError(f"params_file:={arg['params_file']!r}: no such file")
    if live_view and not demo.port_free(live_port):
        raise LaunchArgumentError(f"live_view_port:={live_port}: 127.0.0.1:{live_port} is in use "
                                  "(pick another port or live_view:=false)")  # fmt: skip
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    bus = f"unix:path=/tmp/tensegrity_qd_sim/domain{domain}/system_bus_socket"
    robots = checked("robots", arg["robots"], demo.positive_int)
    if arg["mocap_bridge"] not in ("shared", "per_robot"):
        raise LaunchArgumentError(f"mocap_bridge:={arg['mocap_bridge']!r}: shared or per_robot")
    shared_bridge = arg["mocap_bridge"] == "shared"
    fleet = None
    if robots > 1:  # one params file: each robot's nodes keyed /robot_i/<node>, the lab's robots
        import tempfile
        from pathlib import Path

        import yaml

        from tensegrity_bringup.fleet_graph import sim_fleet_params, write_params, write_sim_fleet

        folder = tempfile.mkdtemp(prefix=f"tqd_fleet_{domain}_")
        fleet_file, fleet = write_sim_fleet(robots, Path(folder))
        with open(base) as f:
            one = yaml.safe_load(f)
        one["qtm_bridge"]["ros__parameters"].update(
            {"port": qtm_port, "stream_rate": demo.mocap_stream_rate(rtf, divisor)})
        base = str(write_params(Path(folder) / "fleet_params.yaml",
                                sim_fleet_params(one, fleet, fleet_file,
                                                 bridge=arg["mocap_bridge"])))

    def node(package: str, executable: str, overrides: dict | None = None, **kw: object) -> Node:
        params = [base, *([overrides] if overrides else []), *extra]
        return Node(package=package, executable=executable, name=executable, output="screen",
                    parameters=params, sigterm_timeout=STOP_TIMEOUT.get(executable, "20"),
                    **kw)  # fmt: skip

    lab = node("tensegrity_sim", "sim_lab", {"real_time_factor": rtf, "seed": planner["seed"],
                                             "qtm_port": qtm_port})  # fmt: skip
    if fleet is None:
        robot_nodes = [
            node("tensegrity_driver", "motor_driver", additional_env={"DBUS_SYSTEM_BUS_ADDRESS": bus}),
            node("mocap_bridge", "qtm_bridge", {"port": qtm_port,
                                                "stream_rate": demo.mocap_stream_rate(rtf, divisor)}),
            node("tensegrity_qd", "behavior_descriptor"),
            node("tensegrity_qd", "trial_recorder"),
        ]  # fmt: skip
    else:  # each robot's nodes under its namespace, their parameters keyed /robot_i/<node>
        robot_nodes = [
            n for r in fleet.robots for n in (
                node("tensegrity_driver", "motor_driver", namespace=r.name,
                     additional_env={"DBUS_SYSTEM_BUS_ADDRESS": bus}),
                *(() if shared_bridge else (node("mocap_bridge", "qtm_bridge", namespace=r.name),)),
                node("tensegrity_qd", "behavior_descriptor", namespace=r.name),
                node("tensegrity_qd", "trial_recorder", namespace=r.name))
        ]  # fmt: skip
    views = [node("tensegrity_live", "viz_publisher")] if fleet is None else [
        node("tensegrity_live", "viz_publisher", namespace=r.name) for r in fleet.robots]  # fmt: skip
    # the fleet's shared bridge is no one robot's: its exit ends the graph
    bridges = [node("mocap_bridge", "qtm_bridge")] if fleet is not None and shared_bridge else []
    peers = [*bridges, *robot_nodes, *views]
    if live_view:
        peers.append(node("tensegrity_live", "live_view", {"port": live_port}))
    map_elites = node("tensegrity_qd", "map_elites", planner)
    return [
        LogInfo(msg=f"experiment folder: {planner['results_dir']}/{planner['experiment_id'] or '<new id>'}"
                    f" (ROS_DOMAIN_ID={domain}, QTM port {qtm_port})"),
        lab, *peers, map_elites,
        *ordered_end(map_elites, peers, lab, robots=robot_nodes if fleet is not None else ()),
    ]  # fmt: skip


def generate_launch_description() -> LaunchDescription:
    """The simulated lab's graph, one process per node, with demo's options as arguments."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        OpaqueFunction(function=graph),
    ])  # fmt: skip
