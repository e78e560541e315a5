"""Navigation with a repertoire (full ROS 2 installs with launch_ros): `make navigate`'s graph.

    ros2 launch tensegrity_bringup navigate.launch.py [repertoire:=EXPERIMENT_DIR]
        [goals:='0.3,0.1 0.2,0.4' | goals:=none | random_goals:=N] [adapt:=true] [tolerance:=0.1]
        [max_steps:=10] [damage:='motor_gains=1,0.5,1 floor_friction=0.6'] [damage_before:=K]
        [seed:=0] [rtf:=0] [cooldown:=1.0] [results:=results/navigation] [run_id:=NAME]
        [live_view:=true] [live_view_port:=8765] [lab:=sim | lab:=real params:=YOUR_LAB.yaml]

``lab:=sim`` (default): the simulated lab, the navigator, the live view and ``nav_goals`` (the
goals one after the other; ``ros2 action send_goal /navigate ...`` works beside it too), on
config/sim_lab.yaml. ``lab:=real``: the real lab's nodes (no sim_lab, wall clock) on ``params``
(default config/lab.yaml: edit a copy), no damage. Every argument, the repertoire and every goal
are checked with ``navigate``'s own checks before any node starts (a bad one: the reason, nothing
started). When the last goal has run, ``nav_goals`` rebuilds the report from the bags alone
(``<results>/<run_id>/report``) and the launch ends in ``make navigate``'s order
(tensegrity_bringup.launch_graph.ordered_end: nav_goals, then every other node with the motors
confirmed at 0, the lab last); Ctrl-C stops it in the same order (the goal canceled first).
Mirrors config/nav_graph.yaml, which the ``navigate`` command runs where ``launch`` is absent.
"""

import argparse
import os
from datetime import UTC, datetime
from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from tensegrity_bringup import navigate
from tensegrity_bringup.launch_graph import LaunchArgumentError, ordered_end

ARGUMENTS = [  # name, default, description (navigate's flag)
    ("repertoire", "", "experiment folder with checkpoint.json (empty: the shipped small one)"),
    ("arm", "map_elites", "archive of that experiment"),
    ("goals", " ".join(navigate.DEFAULT_GOALS),
     "targets 'x,y x,y ...' in m (mocap frame); none: no goal sequence, the navigator serves "
     "/navigate until Ctrl-C (ros2 action send_goal --feedback /navigate ...)"),
    ("random_goals", "0", "N random targets instead (0: use goals)"),
    ("tolerance", "0.1", "goal tolerance, m"),
    ("max_steps", "10", "step budget per goal"),
    ("adapt", "true", "GP correction of the elites' displacements"),
    ("damage", "", "simulated damage 'motor_gains=G1,G2,G3 floor_friction=F' (empty: none)"),
    ("damage_before", "0", "apply the damage before goal K (0: the middle goal)"),
    ("seed", "0", "simulator and random-goal seed"),
    ("rtf", "0", "simulated real-time factor (0 = as fast as the graph keeps up)"),
    ("cooldown", "1.0", "settling time after each step, s"),
    ("results", "results/navigation", "results folder (the run: <results>/<run_id>)"),
    ("run_id", "", "the run's folder name (empty: a new one)"),
    ("live_view", "true", "start live_view (the Foxglove WebSocket server)"),
    ("live_view_port", "8765", "live_view port on 127.0.0.1"),
    ("lab", "sim", "sim (the simulated lab) or real (the lab of params)"),
    ("params", "", "real lab: your edited copy of config/lab.yaml (default: the shipped one)"),
]  # fmt: skip
LAB_NODES = [
    ("tensegrity_driver", "motor_driver"),
    ("mocap_bridge", "qtm_bridge"),
    ("tensegrity_qd", "behavior_descriptor"),
    ("tensegrity_qd", "trial_recorder"),
    ("tensegrity_live", "viz_publisher"),
]


def _flags(arg: dict[str, str]) -> list[str]:
    """The launch arguments as ``navigate``'s command-line flags."""
    flags = ["--arm", arg["arm"], "--tolerance", arg["tolerance"], "--max-steps", arg["max_steps"],
             "--seed", arg["seed"], "--rtf", arg["rtf"], "--cooldown", arg["cooldown"],
             "--results", arg["results"], "--live-view-port", arg["live_view_port"]]  # fmt: skip
    if arg["repertoire"]:
        flags += ["--repertoire", arg["repertoire"]]
    if arg["run_id"]:
        flags += ["--run-id", arg["run_id"]]
    if int(arg["random_goals"] or 0) > 0:
        flags += ["--random-goals", arg["random_goals"]]
    elif arg["goals"].strip() == "none":  # serve /navigate: the repertoire and the rest checked
        flags += ["--goals", *navigate.DEFAULT_GOALS]
    else:
        flags += ["--goals", *arg["goals"].split()]
    for item in arg["damage"].split():
        flags += ["--damage", item]
    if int(arg["damage_before"] or 0) > 0:
        flags += ["--damage-before", arg["damage_before"]]
    if arg["adapt"].lower() not in ("true", "1", "yes"):
        flags.append("--no-adapt")
    if arg["live_view"].lower() not in ("true", "1", "yes"):
        flags.append("--no-live-view")
    return flags


def checked_arguments(arg: dict[str, str]) -> argparse.Namespace:
    """``navigate``'s parse and checks of the arguments; LaunchArgumentError with its reason."""
    if arg["lab"] not in ("sim", "real"):
        raise LaunchArgumentError(f"lab:={arg['lab']}: expected sim or real")
    if arg["lab"] == "real" and arg["damage"]:
        raise LaunchArgumentError("damage:= is the simulated robot's; the real lab has none")
    try:
        return navigate.parse_args(_flags(arg), exit_on_error=False)
    except ValueError as exc:
        raise LaunchArgumentError(str(exc)) from None


def graph(context: LaunchContext) -> list:
    """The nodes with the checked arguments (a bad one raises before any node starts)."""
    arg = {name: LaunchConfiguration(name).perform(context) for name, _d, _h in ARGUMENTS}
    args = checked_arguments(arg)
    real = arg["lab"] == "real"
    serve_only = arg["goals"].strip() == "none" and int(arg["random_goals"] or 0) <= 0
    bringup = get_package_share_directory("tensegrity_bringup")
    lab_params = arg["params"] or os.path.join(bringup, "config", "lab.yaml" if real else "sim_lab.yaml")
    if not Path(lab_params).is_file():
        raise LaunchArgumentError(f"params:={lab_params}: no such file")
    nav_yaml = os.path.join(get_package_share_directory("tensegrity_nav"), "config", "navigator.yaml")
    rid = args.run_id or f"nav-launch-s{args.seed}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}"
    run_dir = args.results.resolve() / rid
    run_dir.mkdir(parents=True, exist_ok=True)
    qtm_port = navigate.free_port()
    overrides = navigate.graph_parameters(args, run_dir, qtm_port)
    if real:  # the lab's own ports and clock; no simulated damage
        for name in ("qtm_bridge", "sim_lab"):
            overrides.pop(name)
        overrides["navigator"]["ros__parameters"]["use_sim_time"] = False
    overrides["trial_recorder"]["ros__parameters"]["use_sim_time"] = not real
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    bus = f"unix:path=/tmp/tensegrity_qd_sim/domain{domain}/system_bus_socket"

    def node(package: str, executable: str, *extra: str, **kw: object) -> Node:
        own = overrides.get(executable, {}).get("ros__parameters", {})
        # The navigator's process holds two nodes (navigator, navigator_io): a name (a __node
        # remap) would rename both; without one its overrides go to /** (navigator_io ignores
        # them) and each node keeps the name it gives itself.
        name = {} if executable == "navigator" else {"name": executable}
        return Node(package=package, executable=executable, output="screen",
                    parameters=[lab_params, *extra, own], **name, **kw)  # fmt: skip

    lab = None if real else node("tensegrity_sim", "sim_lab")
    peers = []
    for package, executable in LAB_NODES:
        env = {} if real or executable != "motor_driver" else {"DBUS_SYSTEM_BUS_ADDRESS": bus}
        peers.append(node(package, executable, additional_env=env))
    if not args.no_live_view:
        peers.append(node("tensegrity_live", "live_view"))
    navigator = node("tensegrity_nav", "navigator", nav_yaml)
    where = "real lab " + lab_params if real else "simulated lab"
    if serve_only:  # Ctrl-C ends it: the navigator first (it cancels a running drive)
        first, text = navigator, f"navigate: serving /navigate, run {run_dir} ({where})"
    else:  # nav_goals ends it (after the report); Ctrl-C stops it first (the goal canceled)
        overrides["nav_goals"]["ros__parameters"]["report_from"] = str(run_dir)
        first = node("tensegrity_nav", "nav_goals")
        peers.append(navigator)
        text = f"navigate: {len(args.goal_list)} goals, run {run_dir} ({where})"
    return [LogInfo(msg=text), *([lab] if lab else []), *peers, first,
            *ordered_end(first, peers, lab)]  # fmt: skip


def generate_launch_description() -> LaunchDescription:
    """The navigation graph; ends when the goals ran and the report is written."""
    return LaunchDescription([
        *(DeclareLaunchArgument(name, default_value=default, description=text)
          for name, default, text in ARGUMENTS),
        OpaqueFunction(function=graph),
    ])  # fmt: skip
