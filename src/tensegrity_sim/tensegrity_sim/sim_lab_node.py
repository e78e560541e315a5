"""`sim_lab` node: the simulated lab that the unchanged driver and bridge run against.

One process holds: the MuJoCo robot (:mod:`tensegrity_sim.physics`), a Qualisys RT server on
127.0.0.1 streaming the tracked motor struts at the camera rate of SIM time
(:mod:`tensegrity_sim.qtm_server`), and the BLE motor struts on a private D-Bus system bus
(:mod:`tensegrity_sim.dbus_bus`, :mod:`tensegrity_sim.ble_struts`) whose command writes drive
the motors in the physics. It publishes ``/clock`` (so every node can run with
``use_sim_time``), the ground truth (``/sim/robot_pose``, ``/sim/rigid_bodies``) and physics
faults (``/sim/faults``). Faults of the QTM and BLE side and damage of the robot (``motor_gains``:
each motor's fraction of its commanded rotor speed, 0 = dead; ``floor_friction``: factor on the
strut-floor friction; see :class:`tensegrity_sim.physics.Damage`) are parameters, settable at
start and at runtime.

Several robots (``robots: N``, issue 27): N physics worlds in this one process (measured against
N worker processes: ``tests/benchmarks/bench_fleet_physics.py``), one ``/clock``, one QTM stream
carrying every robot's bodies, every robot's struts on the one bus; robot ``i`` is ``robot_i``
(:mod:`tensegrity_sim.fleet_layout`: names, seeds, its arena's place) and its per-robot topics
(lockstep, schedule, ground truth, faults, interventions, the pacing stream) are under
``/robot_i/``. A hold of any robot's driver holds the whole lab, and so does any robot's
scheduled start until its drive begins (or the rest-timeout rule gives it up): a hand-off late on
the wall clock never moves a start on the lab clock. A robot its planner calls idle (its next
drive waits for the others: ``IDLE_TOPIC``, :mod:`tensegrity_sim.start_gate`) waits at its start
alone, its world frozen, and holds the lab again from the lab time its planner names when the wait
ends. One robot (N = 1) is exactly the one-robot lab: no namespace, the same names, bytes and
determinism.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import json
import math
import os
import struct
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import InvalidHandle
from rclpy.executors import Executor, ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String

from tensegrity_common import (
    HELD_TOPIC,
    HOLD_TOPIC,
    IDLE_TOPIC,
    LOCKSTEP_QOS,
    REST_TOPIC,
    SCHEDULED_TOPIC,
    helper_node,
    init_without_signal_handlers,
    install_stop_handlers,
    make_executor,
    robot_topic,
    spin_until_stopped,
)
from tensegrity_msgs.msg import RigidBody, RigidBodyArray
from tensegrity_sim import lab_state
from tensegrity_sim.ble_struts import BleStrutLab, StrutSpec
from tensegrity_sim.dbus_bus import DbusDaemon
from tensegrity_sim.drive_hold import DriveHolds
from tensegrity_sim.fleet_layout import (
    DEFAULT_SPACING,
    SINGLE_ADDRESSES,
    SINGLE_BLE_NAMES,
    SINGLE_BODIES,
    STRUTS_PER_ROBOT,
    RobotLayout,
    fleet_layout,
    robot_seed,
    write_fleet_file,
)
from tensegrity_sim.physics import (
    Damage,
    NoiseModel,
    PhysicsFault,
    TensegrityPhysics,
)
from tensegrity_sim.qtm_server import QtmServer
from tensegrity_sim.robots import DEFAULT_ROBOT, load_robot
from tensegrity_sim.start_gate import StartGate
from tensegrity_sim.start_hold import GIVE_UP, SUPERSEDED, StartHold

INTERVENTIONS_TOPIC = "/lab/interventions"  # std_msgs/String, one per lab-assistant reset
# A robot's own topics, relative: the one robot's at the root, a fleet's robot_i's under /robot_i
ROBOT_TOPICS = {"truth": "sim/rigid_bodies", "pose": "sim/robot_pose", "faults": "sim/faults",
                "interventions": INTERVENTIONS_TOPIC.lstrip("/"),
                "mocap": "mocap/rigid_bodies"}  # fmt: skip
PARALLEL_STEPS = 20  # owed steps per robot from which a fleet steps its worlds in threads
LAB_SAMPLE_PERIOD = 1.0  # s: longest single MuJoCo call of an advance (physics.step chunks)
CLOCK_REPEAT = 0.1  # wall s: a held lab repeats its /clock (best effort in every node) this often
PLANNER_CHECK = 0.25  # wall s: a lab held at a scheduled start looks for the planner this often
PACING_POLL_S = 0.001  # wall s: a lab waiting for the graph's mocap stream looks this often


PR_SET_NAME = 15  # prctl: the calling thread's name in the OS (top -H, /proc/<pid>/task/*/comm)
try:
    _LIBC: ctypes.CDLL | None = ctypes.CDLL("libc.so.6", use_errno=True)
except OSError:  # not glibc Linux: threads keep the process's name
    _LIBC = None


def name_os_thread(name: str | None = None) -> None:
    """Give the calling thread its Python name (or ``name``) in the OS, at most 15 bytes.

    So ``top -H``, ``/proc/<pid>/task/<tid>/schedstat`` and profilers tell the physics thread and
    its workers apart from the process's other threads.
    """
    if _LIBC is not None:
        text = (name or threading.current_thread().name).encode()[:15]
        _LIBC.prctl(PR_SET_NAME, ctypes.c_char_p(text), 0, 0, 0)


class PauseStats:
    """Wall seconds of every pause of the physics of one kind: count, total, longest, long ones."""

    def __init__(self) -> None:
        self.count = 0
        self.total = 0.0
        self.longest = 0.0
        self.over_half = 0  # pauses > 0.5 s
        self.over_one = 0  # pauses > 1 s (the bridge's stall timeout on the wall clock)

    def add(self, seconds: float) -> None:
        """One pause."""
        self.count += 1
        self.total += seconds
        self.longest = max(self.longest, seconds)
        self.over_half += seconds > 0.5
        self.over_one += seconds > 1.0

    def as_dict(self) -> dict[str, float]:
        """JSON figures."""
        return {"count": self.count, "total_s": round(self.total, 4),
                "longest_s": round(self.longest, 4), "over_0.5_s": self.over_half,
                "over_1_s": self.over_one}  # fmt: skip


class ListenerCheck:
    """Whether a publisher has subscribers, asked of the middleware at most every ``period`` s.

    The ground truth goes out at 50 Hz of sim time per robot, 1000 messages a wall second flat
    out; nobody may be listening (the live view, a test): then they are not built at all.
    ``count`` returns the publisher's subscription count (rclpy: ``get_subscription_count``).
    """

    def __init__(self, count: Callable[[], int], period: float = 0.25) -> None:
        self.count = count
        self.period = period
        self._checked = -math.inf
        self._listened = True

    def __call__(self, now: float) -> bool:
        """True when the publisher had a subscriber at the last check (monotonic ``now``)."""
        if now - self._checked >= self.period:
            self._checked = now
            try:
                self._listened = self.count() > 0
            except Exception:  # the context is shutting down: publishing would fail anyway
                self._listened = True
        return self._listened


def subscription_count(*publishers: Any) -> Callable[[], int]:
    """The subscriptions of ``publishers`` together, counted when called."""
    return lambda: sum(int(p.get_subscription_count()) for p in publishers)


class StartupInterrupted(Exception):
    """SIGINT/SIGTERM arrived while the lab was starting (its servers are stopped again)."""


def default_dbus_socket() -> str:
    """Per-domain default socket path of the simulated system bus."""
    domain = os.environ.get("ROS_DOMAIN_ID", "0")
    return f"/tmp/tensegrity_qd_sim/domain{domain}/system_bus_socket"


def rotation_to_quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = float(np.trace(r))
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = math.sqrt(max(0.0, 1.0 + r[i, i] - r[j, j] - r[k, k])) * 2
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = s / 4
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    q[3] = (r[k, j] - r[j, k]) / s
    return (q[0], q[1], q[2], q[3])


def seconds_to_msg(seconds: float) -> TimeMsg:
    """Seconds to builtin_interfaces/Time."""
    ns = round(seconds * 1e9)
    return TimeMsg(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def damage_of(motor_gains: Any, floor_friction: Any) -> Damage:
    """Damage from the ``motor_gains`` and ``floor_friction`` parameters (ValueError names it)."""
    gains = [float(g) for g in motor_gains]
    return Damage(motor_gains=tuple(gains), floor_friction=float(floor_friction))  # type: ignore[arg-type]


@dataclasses.dataclass(eq=False)
class SimRobot:
    """One robot of the lab: its world, its motors' commands, its lockstep and its schedule.

    ``holds`` (received)/``rest_request``/``commanded`` are written by ROS and BLE callbacks, the
    rest only by the physics thread.
    """

    layout: RobotLayout
    physics: TensegrityPhysics
    seed: int
    damage: Damage
    reset_seed: int = 0
    commanded: list[int] = dataclasses.field(default_factory=lambda: [0, 0, 0])
    interventions: int = 0
    # its driver's holds, every message followed in order (drive_hold.py)
    holds: DriveHolds = dataclasses.field(default_factory=DriveHolds)
    rest_request: float | None = None  # a new schedule the physics thread has not seen
    # its planner's idleness (a fleet: its next drive waits for the others) and resumes
    gate: StartGate = dataclasses.field(default_factory=StartGate)
    start_watch: StartHold | None = None  # the give-up rule of the hold at its start, if held
    scheduler: frozenset[tuple[int, ...]] = frozenset()  # the publishers of its schedule
    mocap_stamp: float = math.nan  # newest stamp of this robot's graph mocap stream
    mocap_seen: float = 0.0  # monotonic time of its last message
    pacing: Any = None  # the subscription to that stream (taken from, never spun)
    # the physics thread's state of this robot (the lab loop)
    owed: int = 0  # physics steps not taken yet
    applied: tuple[int, int, int] = (0, 0, 0)
    # its own frame count: the lab's frames its world has advanced through (its step pattern,
    # schedule and quiet time count in them); a fleet's robot waiting at a scheduled start does
    # not advance (frozen), one robot always does (the lab holds instead)
    frame: int = 0
    bodies: list[Any] = dataclasses.field(default_factory=list)  # its last tracked bodies
    bodies_frame: int = -1  # the frame they are of (-1: none; a reset invalidates them)
    quiet_since: int | None = None  # frame since which the motors are off
    rest: float = 0.0  # the planner's schedule: rest between drives (s)
    rest_frames: int = 0
    start_frame: int | None = None  # its next drive starts here at the earliest
    reset_pending: bool = False  # a new schedule: back at the start pose on a stream frame
    pubs: dict[str, Any] = dataclasses.field(default_factory=dict)
    offset: np.ndarray | None = None  # m, added to every position it reports (None: at 0)
    truth_listened: Callable[[float], bool] = lambda _now: True  # its ground truth has readers

    @property
    def label(self) -> str:
        """How logs name it: '' for the one robot, else 'robot_i: '."""
        return f"{self.layout.namespace}: " if self.layout.namespace else ""

    def place(self, position: np.ndarray) -> np.ndarray:
        """A position of its world in the mocap frame (its arena's place)."""
        return position if self.offset is None else position + self.offset


class SimLabNode(Node):
    """Thin ROS shell: steps the physics in a thread, paces it, serves QTM and BLE."""

    def __init__(self, stop_requested: threading.Event | None = None) -> None:
        super().__init__("sim_lab")
        # Set by SIGINT/SIGTERM (main): start-up gives up at its next step, servers stopped.
        self.stop_requested = stop_requested or threading.Event()
        d = self.declare_parameter
        self.rtf: float = float(d("real_time_factor", 1.0).value)
        seed = int(d("seed", 0).value)
        noise_name = str(d("noise", "default").value)
        robot_name = str(d("robot", DEFAULT_ROBOT).value)  # tensegrity_sim.robots: name or .json
        tracking_noise = float(d("tracking_noise_m", 0.0).value)
        # Robots hosted (issue 27): 1 = the one-robot lab; N > 1: robot_1..robot_N
        # (tensegrity_sim.fleet_layout), each its own world, struts, bodies and arena.
        robots = d("robots", 1).value
        spacing = float(d("robot_spacing", DEFAULT_SPACING).value)
        fleet_file = str(d("fleet_file", "").value)  # write the fleet file of the robots here
        bodies = list(d("bodies", list(SINGLE_BODIES)).value)
        qtm_host = str(d("qtm_host", "127.0.0.1").value)
        qtm_port = int(d("qtm_port", 22223).value)
        self.frequency = float(d("qtm_frequency", 300.0).value)
        self.clock_period = float(d("clock_period", 0.01).value)
        # Faster than real time, /clock goes out at most every `clock_wall_period` wall seconds
        # (and at every lockstep hold): each /clock message wakes every node on sim time, and
        # at 0.02 sim-s it was a third of the graph's CPU flat out. Real time is unchanged.
        self.clock_wall_period = float(d("clock_wall_period", 0.025).value)
        # Wall seconds between batched QTM sends when running flat out (real time sends each
        # frame on its own: the loop flushes before every sleep).
        self.batch_wall_period = float(d("qtm_batch_period", 0.002).value)
        self.ground_truth_divisor = max(1, int(d("ground_truth_divisor", 6).value))
        self.arena_radius = float(d("arena_radius", 1.0).value)
        self.settle_delay = float(d("settle_delay", 1.0).value)
        socket_path = str(d("dbus_socket", "").value) or default_dbus_socket()
        ble_names = list(d("ble_names", list(SINGLE_BLE_NAMES)).value)
        ble_addresses = list(d("ble_addresses", list(SINGLE_ADDRESSES)).value)
        encoding = str(d("ble_encoding", "ascii").value)
        terminator = str(d("ble_terminator", "").value)
        # Strut safety contract: motor off when no valid command for this long (0 = no watchdog).
        watchdog = float(d("ble_watchdog_timeout", 0.5).value)
        self.frame_id = str(d("frame_id", "mocap").value)
        for name in ("occluded_bodies", "absent_struts", "ignore_writes_struts"):
            d(name, [""])
        d("frame_drop_probability", 0.0)
        d("qtm_measuring", True)
        d("drop_link", "")
        d("qtm_restart", False)
        d("motor_gains", [1.0, 1.0, 1.0])
        d("floor_friction", 1.0)
        # Deterministic resume (lab_state.py): snapshots at every drive's end into `state_dir`
        # ('' = none); `resume_after` >= 0: continue from the one of the drive that ended then.
        state_dir = str(d("state_dir", "").value)
        self.state_dir = Path(state_dir) if state_dir else None
        resume_after = float(d("resume_after", -1.0).value)
        self.state_keep = int(d("state_keep", 10).value)
        self.stats_file = str(d("stats_file", "").value)  # JSON figures of every pause, at exit
        pacing_qos = str(d("pacing_qos", "sensor_data").value)

        if self.rtf < 0:
            raise ValueError(
                f"real_time_factor must be >= 0 (0 = as fast as possible), got {self.rtf}"
            )
        if self.clock_period <= 0 or self.clock_wall_period < 0:
            raise ValueError(
                f"clock_period must be > 0 and clock_wall_period >= 0, got {self.clock_period} "
                f"and {self.clock_wall_period}"
            )
        if 0 < self.rtf <= 1.0:
            self.clock_wall_period = 0.0  # real time (or slower): every clock_period
        if pacing_qos not in ("sensor_data", "reliable"):
            raise ValueError(f"pacing_qos must be 'sensor_data' or 'reliable', got {pacing_qos!r}")
        if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
            raise ValueError(f"robots must be an integer >= 1 (robots hosted), got {robots!r}")
        if robots == 1 and len(bodies) != 3:
            raise ValueError(f"bodies needs exactly 3 names (the motor struts), got {bodies}")
        if robots == 1 and (len(ble_names) != 3 or len(ble_addresses) != 3):
            raise ValueError("ble_names and ble_addresses need exactly 3 entries (3 motor struts)")
        # names, addresses and places of the robots; ValueError names a collision
        layouts = fleet_layout(robots, bodies, ble_names, ble_addresses, spacing)
        if robots > 1 and (state_dir or resume_after >= 0):
            raise ValueError(
                f"state_dir / resume_after (deterministic resume) are for one robot; robots is "
                f"{robots} (a resumed fleet run starts from the robots' start poses)"
            )
        robot = load_robot(robot_name)  # ValueError names an unknown robot or a bad file
        if noise_name == "none":
            noise = NoiseModel.none()
        elif noise_name == "default":  # the robot's own noise model
            noise = dataclasses.replace(robot.noise, tracking_noise_m=tracking_noise)
        else:
            raise ValueError(f"noise must be 'default' or 'none', got {noise_name!r}")
        top_damage = damage_of(
            self.get_parameter("motor_gains").value, self.get_parameter("floor_friction").value
        )
        # A fleet's robots are damaged each on its own: robot_<i>.motor_gains / .floor_friction
        # (default: the top-level values), at start and at runtime.
        self.damage_params: dict[str, tuple[int, str]] = {}
        damages = [top_damage]
        if robots > 1:
            damages = []
            for layout in layouts:
                key = layout.namespace
                gains = d(f"{key}.motor_gains", list(top_damage.motor_gains)).value
                friction = d(f"{key}.floor_friction", top_damage.floor_friction).value
                damages.append(damage_of(gains, friction))
                self.damage_params[f"{key}.motor_gains"] = (layout.index - 1, "motor_gains")
                self.damage_params[f"{key}.floor_friction"] = (layout.index - 1, "floor_friction")
        if fleet_file:
            try:
                write_fleet_file(fleet_file, layouts)
            except OSError as exc:
                raise ValueError(f"fleet_file {fleet_file!r}: cannot write it ({exc})") from None

        # The lab steps only up to a frame someone looks at and checks for faults after every such
        # advance; it needs no yaw samples in between (the graph unwraps yaw from the mocap
        # stream), so each advance is one MuJoCo call: fewer GIL round trips on the serial path.
        # The physics knows its bodies by their model names; the lab streams them by the robot's.
        config = robot.physics_config(body_names=SINGLE_BODIES, sample_period=LAB_SAMPLE_PERIOD)
        self.robots: list[SimRobot] = []
        for layout, damage in zip(layouts, damages, strict=True):
            if self.stop_requested.is_set():
                raise StartupInterrupted("building the robots' worlds")
            own_seed = robot_seed(seed, layout.index)
            offset = None if layout.centre == (0.0, 0.0) else np.array([*layout.centre, 0.0])
            self.robots.append(SimRobot(
                layout, TensegrityPhysics(config, noise, own_seed, damage), own_seed, damage,
                reset_seed=own_seed, offset=offset))  # fmt: skip
        self.physics = self.robots[0].physics  # the one robot's (snapshots, resume)
        self.body_names = [b for r in self.robots for b in r.layout.bodies]
        self.seed = seed
        self.resume: lab_state.LabSnapshot | None = None
        # a resumed lab continues its clock after every snapshot so far (times never repeat)
        self.first_frame = max(lab_state.frames(self.state_dir), default=0) if self.state_dir else 0
        if resume_after >= 0:
            self.resume = self.find_snapshot(resume_after)
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        # a fleet steps its worlds side by side when much is owed (flat out): MuJoCo's mj_step
        # releases the GIL (bench_fleet_physics.py: 1.4-1.65x over one thread on 2 cores)
        self.pool = ThreadPoolExecutor(len(self.robots), "physics-robot",
                                       initializer=name_os_thread) if robots > 1 else None

        self.clock_pub = self.create_publisher(Clock, "/clock", QoSProfile(depth=10))
        for r in self.robots:
            t = r.layout.topic
            r.pubs["truth"] = self.create_publisher(
                RigidBodyArray, t(ROBOT_TOPICS["truth"]), qos_profile_sensor_data
            )
            r.pubs["pose"] = self.create_publisher(
                PoseStamped, t(ROBOT_TOPICS["pose"]), qos_profile_sensor_data
            )
            r.truth_listened = ListenerCheck(subscription_count(r.pubs["truth"], r.pubs["pose"]))
            r.pubs["faults"] = self.create_publisher(
                String, t(ROBOT_TOPICS["faults"]), QoSProfile(depth=10)
            )
            # Each time the lab assistant carries the robot back into the arena: in a real lab a
            # person does it, so the planner counts it as a human intervention (trial metadata,
            # Table I).
            r.pubs["interventions"] = self.create_publisher(
                String, t(ROBOT_TOPICS["interventions"]), 10
            )
        # Pacing to the graph: the mocap stream's newest stamp (raw CDR, no deserialisation).
        self.max_mocap_lag = float(d("max_mocap_lag", 0.25).value)
        # every pause of the physics (wall s) by kind: logged and written at the end
        self.pauses = {"hold": PauseStats(), "start hold": PauseStats(),
                       "pacing wait": PauseStats()}  # fmt: skip
        self.pacing_gave_up = 0  # pacing waits ended by a quiet stream, not by the graph
        self.clock_repeats = 0  # /clock repeated during a long hold
        self.snapshots = 0
        # The lab reads only the newest stamp, when it checks (every 30th frame): each robot's
        # subscription keeps its newest message (depth 1) on a helper node nobody spins, and the
        # physics thread takes it then (`poll_mocap`). A callback for every message (300 Hz per
        # robot at real time, 1200 for a fleet of 4) was most of the lab's main thread.
        self.pacing_node = helper_node(self, "pacing")
        if self.max_mocap_lag > 0:
            # reliable on the sim graph (its bridge is): a lost sample (the newest stamp before
            # the lab waits) would hold the lab until the stream counts as quiet (1 s wall)
            pacing = QoSProfile(
                depth=1,
                reliability=ReliabilityPolicy.RELIABLE if pacing_qos == "reliable"
                else qos_profile_sensor_data.reliability,
            )  # fmt: skip
            for r in self.robots:
                r.pacing = self.pacing_node.create_subscription(
                    RigidBodyArray, r.layout.topic(ROBOT_TOPICS["mocap"]),
                    lambda _msg: None, pacing, raw=True,
                )  # fmt: skip
        # Lockstep with the motor driver (its `sim_lockstep`, tensegrity_driver/sim_lockstep.py):
        # the physics holds where the driver asks (at motors-on before the start is written, at
        # motors-off until the stop is), so a drive is as long in the physics as stamped however
        # fast the lab runs. A hold nobody releases within `lockstep_timeout` wall seconds
        # (the driver died) is dropped: a dead driver cannot freeze the lab. In a fleet every
        # robot's driver holds the whole lab (one clock) on its own robot's topics.
        self.lockstep_timeout = float(d("lockstep_timeout", 2.0).value)
        self.hold_changed = threading.Event()
        # The planner's schedule (deterministic mode, tensegrity_common.lockstep): every drive
        # starts exactly `rest` s after the previous one ended; the lab runs the rest and holds
        # there until the drive begins: never gives up while the planner (the schedule's
        # publisher) is in the ROS graph; once it has been gone `rest_timeout` wall s, runs on.
        # In a fleet each robot has its own schedule (and planner client); the lab holds while
        # any robot's scheduled start has come and its drive has not begun.
        self.rest_timeout = float(d("rest_timeout", 20.0).value)
        if not self.rest_timeout >= 0:
            raise ValueError(f"rest_timeout must be >= 0 wall s, got {self.rest_timeout}")
        self.start_gave_up = 0  # scheduled starts given up: the experiment is not exact after
        self.start_superseded = 0  # scheduled starts a new planner's arrival ended
        for r in self.robots:
            ns = r.layout.namespace
            r.pubs["held"] = self.create_publisher(Clock, robot_topic(HELD_TOPIC, ns), LOCKSTEP_QOS)
            self.create_subscription(Clock, robot_topic(HOLD_TOPIC, ns),
                                     self.robot_callback(self.on_hold, r), LOCKSTEP_QOS,
                                     raw=True)  # fmt: skip
            self.create_subscription(Float64, robot_topic(REST_TOPIC, ns),
                                     self.robot_callback(self.on_rest, r), LOCKSTEP_QOS)  # fmt: skip
            self.create_subscription(Float64, robot_topic(IDLE_TOPIC, ns),
                                     self.robot_callback(self.on_idle, r), LOCKSTEP_QOS)  # fmt: skip
            # how each schedule began (start pose or a resumed experiment's snapshot): the
            # planner re-centres before a resumed run's first trial as the uninterrupted run did
            r.pubs["scheduled"] = self.create_publisher(
                String, robot_topic(SCHEDULED_TOPIC, ns), LOCKSTEP_QOS
            )

        struts = [
            StrutSpec(
                name, address, encoding=encoding, terminator=terminator, watchdog_timeout=watchdog
            )
            for r in self.robots
            for name, address in zip(r.layout.ble_names, r.layout.addresses, strict=True)
        ]
        self.strut_names = [s.name for s in struts]
        self.qtm = QtmServer(self.body_names, qtm_host, qtm_port, self.frequency, seed)
        self.qtm.set_frame_number(self.first_frame)
        self.dbus = DbusDaemon(Path(socket_path))
        started: list[Any] = []
        try:  # nothing the lab started may outlive it, even if a signal lands mid start-up
            self.check_stop("before the QTM server")
            started.append(self.qtm)  # before start: stop() undoes a half-done start too
            self.qtm.start()
            self.check_stop("after the QTM server")
            started.append(self.dbus)
            self.bus_address = self.dbus.start()
            self.check_stop("after the D-Bus daemon")
            self.ble = BleStrutLab(struts, self.bus_address, self.on_speed)
            started.append(self.ble)
            self.ble.start()
            self.check_stop("after the BLE struts")
            self.apply_faults(self.get_parameters([
                "occluded_bodies", "absent_struts", "ignore_writes_struts",
                "frame_drop_probability", "qtm_measuring",
            ]))  # fmt: skip
            self.add_on_set_parameters_callback(self.on_parameters)
            self.thread = threading.Thread(target=self.run, name="physics", daemon=True)
            self.thread.start()
            fleet = ""
            if robots > 1:
                fleet = f", {robots} robots {[r.layout.namespace for r in self.robots]}"
            if fleet_file:
                fleet += f", fleet file {fleet_file}"
            self.get_logger().info(
                f"sim_lab ready: QTM RT on {qtm_host}:{self.qtm.port} "
                f"({self.frequency:.0f} Hz sim), BLE struts {self.strut_names} on "
                f"DBUS_SYSTEM_BUS_ADDRESS={self.bus_address}, "
                f"real_time_factor={self.rtf or 'max'}, robot={robot.name}, noise={noise_name}, "
                f"seed={seed}{fleet}"
            )
        except BaseException:
            self.stop_event.set()
            for server in reversed(started):
                server.stop()
            if self.pool is not None:
                self.pool.shutdown(wait=False)
            raise

    @staticmethod
    def robot_callback(callback: Callable[[SimRobot, Any], None], robot: SimRobot
                       ) -> Callable[[Any], None]:  # fmt: skip
        """A subscription callback of one robot's topic."""
        return lambda msg: callback(robot, msg)

    def check_stop(self, step: str) -> None:
        """Give up start-up (StartupInterrupted) when SIGINT/SIGTERM arrived."""
        if self.stop_requested.is_set():
            self.get_logger().info(f"stop requested during start-up ({step}): stopping")
            raise StartupInterrupted(step)

    def poll_mocap(self) -> None:
        """Take every robot's newest mocap message: its header stamp and when it arrived.

        CDR: 4-byte header, then header.stamp (int32 sec, uint32 nanosec). The arrival is the
        middleware's reception time (system clock) carried over to the monotonic clock.
        """
        for robot in self.robots:
            sub = robot.pacing
            if sub is None:
                continue
            newest = None
            with contextlib.suppress(InvalidHandle), sub.handle:
                while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                    newest = taken
            if newest is None:
                continue
            raw, info = newest
            sec, nanosec = struct.unpack_from("<iI", raw, 4)
            robot.mocap_stamp = sec + nanosec * 1e-9
            now = time.monotonic()
            received = info.get("received_timestamp", 0) if isinstance(info, dict) else 0
            age = time.time() - received * 1e-9 if received > 0 else 0.0
            robot.mocap_seen = now - min(max(age, 0.0), 1.0)

    def on_hold(self, robot: SimRobot, raw: bytes) -> None:
        """The driver's hold (rosgraph_msgs/Clock CDR: 4-byte header, sec, nanosec; 0: none)."""
        sec, nanosec = struct.unpack_from("<iI", raw, 4)
        robot.holds.receive(sec + nanosec * 1e-9 if (sec or nanosec) else None)
        self.hold_changed.set()

    def on_rest(self, robot: SimRobot, msg: Float64) -> None:
        """The planner's schedule: rest between drives (s; <= 0 ends the schedule)."""
        robot.scheduler = self.schedule_publishers(robot)  # the planner now: its hold waits
        robot.rest_request = float(msg.data) if math.isfinite(msg.data) else 0.0
        self.hold_changed.set()

    def on_idle(self, robot: SimRobot, msg: Float64) -> None:
        """The planner: the robot idle (< 0) or a drive pending again from lab time t (>= 0)."""
        robot.gate.receive(float(msg.data) if math.isfinite(msg.data) else 0.0)
        self.hold_changed.set()

    def hold_for_drive(self, sim_time: float, robots: list[SimRobot]) -> list[SimRobot]:
        """At scheduled starts: hold the physics (every robot's world) until a robot has news.

        Returns as soon as any of ``robots`` has a new message of its driver (its hold-now) or
        planner (a schedule, idle) or at stop: the loop follows it and holds again for the others,
        so robots whose starts come together all start on that frame. Never gives a start up
        while that robot's planner (the publisher of its schedule) is in the ROS graph, however
        long it is silent; once it has been out of the graph for `rest_timeout` wall s in a row
        (counted over the whole hold at that start: ``SimRobot.start_watch``), warned and counted,
        the lab runs on: a dead planner does not freeze the lab, and that robot's experiment from
        there is not exact. A new publisher of a robot's schedule (a restarted planner; the dead
        one's entry lingers until its DDS lease runs out) ends its wait at once: its pre-flight
        waits for mocap frames. Returns the robots whose start was given up.
        """
        self.publish_clock(sim_time)
        start = clock_sent = time.monotonic()
        watches: dict[int, StartHold] = {}
        for r in robots:
            if r.start_watch is None:
                r.start_watch = StartHold(self.rest_timeout, start)
            watches[id(r)] = r.start_watch
        checked = -math.inf
        report = max(self.rest_timeout, 1.0)  # a live but silent planner: logged this often
        since = min(w.started for w in watches.values())
        told = int((start - since) / report)  # reports of this hold so far
        at = sim_time + 1 / self.frequency
        gave_up: list[SimRobot] = []
        while not self.stop_event.is_set():
            self.hold_changed.clear()
            if any(r.holds.pending or r.rest_request is not None or r.gate.pending
                   for r in robots):  # fmt: skip
                break
            now = time.monotonic()
            if now - checked >= PLANNER_CHECK:
                checked = now
                silent = False
                for r in robots:
                    watch = watches[id(r)]
                    publishers = self.schedule_publishers(r)
                    if not r.scheduler:  # not in the graph cache yet when the schedule came
                        r.scheduler = publishers
                    present = bool(publishers & r.scheduler)
                    verdict = watch.decide(now, present, newcomer=bool(publishers - r.scheduler))
                    topic = robot_topic(REST_TOPIC, r.layout.namespace)
                    if verdict == SUPERSEDED:
                        self.start_superseded += 1
                        self.get_logger().warning(
                            f"{r.label}no drive began at the scheduled start t={at:.3f} s and a "
                            f"new planner (publisher of {topic}) joined the ROS graph: running on "
                            "until its schedule (which puts the robot back) arrives"
                        )
                    elif verdict == GIVE_UP:
                        self.start_gave_up += 1
                        self.get_logger().warning(
                            f"{r.label}no drive began at the scheduled start t={at:.3f} s and the "
                            f"planner (publisher of {topic}) has been out of the ROS graph for "
                            f"{watch.gone_for(now):.1f} s (rest_timeout "
                            f"{self.rest_timeout:g} s): running on (scheduled start given up, "
                            f"{self.start_gave_up} so far: the experiment from here is NOT exact)"
                        )
                    else:
                        silent = silent or present
                        continue
                    gave_up.append(r)
                if gave_up:
                    break
                if silent and now - since > (told + 1) * report:
                    told += 1
                    who = ", ".join(r.layout.namespace for r in robots if r.layout.namespace)
                    self.get_logger().info(
                        f"still holding at the scheduled start t={at:.3f} s"
                        f"{f' of {who}' if who else ''} after {now - since:.1f} s: the planner "
                        "is in the ROS graph, the lab waits for its drive"
                    )
            clock_sent = self.repeat_clock(sim_time, clock_sent, now)
            self.hold_changed.wait(0.05)
        self.pauses["start hold"].add(time.monotonic() - start)
        return gave_up

    def schedule_publishers(self, robot: SimRobot) -> frozenset[tuple[int, ...]]:
        """Endpoint GIDs of the publishers of a robot's schedule in the ROS graph now."""
        try:
            topic = robot_topic(REST_TOPIC, robot.layout.namespace)
            return frozenset(tuple(i.endpoint_gid)
                             for i in self.get_publishers_info_by_topic(topic))  # fmt: skip
        except Exception:  # the context is shutting down: nobody will drive
            return frozenset()

    def repeat_clock(self, sim_time: float, sent: float, now: float) -> float:
        """While held: /clock again every CLOCK_REPEAT wall s.

        Every node's /clock subscription is best effort, depth 1: a lost held time must not
        leave the driver waiting.
        """
        if now - sent < CLOCK_REPEAT:
            return sent
        self.publish_clock(sim_time)
        self.clock_repeats += 1
        return now

    def hold(self, sim_time: float, robots: list[SimRobot]) -> None:
        """Hold the physics at `sim_time` while the holds of ``robots`` last.

        The time goes out on /clock; a hold-now (a drive's start) is confirmed to its driver, an
        end hold is not (the driver waits for /clock there: a confirmation of an end could be
        taken for that of the next drive's hold-now of the same stamp). Any new message of a
        robot's driver ends its hold (followed by the loop, in order).
        """
        self.publish_clock(sim_time)
        for r in robots:
            if r.holds.now:
                r.pubs["held"].publish(Clock(clock=seconds_to_msg(sim_time)))
        start = clock_sent = time.monotonic()
        waiting = list(robots)
        while not self.stop_event.is_set():
            self.hold_changed.clear()
            waiting = [r for r in waiting if r.holds.holding(sim_time)]
            if not waiting:
                break
            clock_sent = self.repeat_clock(sim_time, clock_sent, time.monotonic())
            if time.monotonic() - start > self.lockstep_timeout:
                for r in waiting:
                    self.get_logger().warning(
                        f"{r.label}the motor driver did not release its hold at "
                        f"t={sim_time:.3f} s within {self.lockstep_timeout:g} s: running on"
                    )
                    r.holds.drop()
                break
            self.hold_changed.wait(0.05)
        self.pauses["hold"].add(time.monotonic() - start)

    def wait_for_graph(self, sim_time: float) -> None:
        """Hold the physics while a robot's mocap stream lags more than `max_mocap_lag`.

        This makes `real_time_factor: 0` mean "as fast as the graph keeps up" and keeps any
        factor honest on a loaded machine. A stream that stopped (no message for 1 s wall, e.g.
        the bridge is reconnecting, or that robot's graph is not up) does not hold the lab.
        """
        start = time.monotonic()
        caught_up = False
        lagging: list[SimRobot] = []
        while not self.stop_event.is_set():
            self.poll_mocap()
            lagging = [r for r in self.robots if not sim_time - r.mocap_stamp <= self.max_mocap_lag]
            if not lagging:
                caught_up = True
                break
            now = time.monotonic()
            if all(now - r.mocap_seen >= 1.0 for r in lagging):  # those went quiet: run on
                if now - start > 0.1:
                    self.pacing_gave_up += 1
                    lag = max(sim_time - r.mocap_stamp for r in lagging)
                    who = "".join(f"{r.layout.namespace} " for r in lagging if r.layout.namespace)
                    self.get_logger().info(
                        f"pacing: the graph's mocap stream {who}lags {lag:.3f} s at "
                        f"t={sim_time:.3f} s and no message came for 1 s (waited "
                        f"{now - start:.3f} s): running on"
                    )
                break
            time.sleep(PACING_POLL_S)
        waited = time.monotonic() - start
        # waits the graph ended; one for an absent stream (the bridge reconnecting or stopped
        # first at the end of a run) counts in pacing_gave_up, one cut by the stop nowhere
        if caught_up and waited > 0.0005:  # a wait, not a check that found the graph caught up
            self.pauses["pacing wait"].add(waited)

    # -- BLE and faults ----------------------------------------------------------------------
    def on_speed(self, strut_index: int, speed: int) -> None:
        """A strut's firmware decoded a command: its robot's motor follows it."""
        robot = self.robots[strut_index // STRUTS_PER_ROBOT]
        with self.lock:
            robot.commanded[strut_index % STRUTS_PER_ROBOT] = int(speed)

    def apply_faults(self, params: list[Parameter]) -> None:
        """Apply fault-injection parameters to the QTM server, the BLE struts and the robots."""
        for p in params:
            value = p.value
            if p.name == "occluded_bodies":
                self.qtm.set_occluded([v for v in value if v])
            elif p.name == "frame_drop_probability":
                self.qtm.set_drop_probability(float(value))
            elif p.name == "qtm_measuring":
                self.qtm.set_measuring(bool(value))
            elif p.name == "qtm_restart" and value:
                threading.Thread(target=self.qtm.restart, daemon=True).start()
            elif p.name == "absent_struts":
                for name in self.strut_names:
                    self.ble.set_absent(name, name in value)
            elif p.name == "ignore_writes_struts":
                for name in self.strut_names:
                    self.ble.set_ignore_writes(name, name in value)
            elif p.name == "drop_link" and value:
                self.ble.drop_link(str(value))
        changes: dict[int, dict[str, Any]] = {}
        for p in params:
            if self.damage_params and p.name in self.damage_params:
                index, key = self.damage_params[p.name]
                changes.setdefault(index, {})[key] = p.value
            elif not self.damage_params and p.name in ("motor_gains", "floor_friction"):
                changes.setdefault(0, {})[p.name] = p.value
        for index, change in sorted(changes.items()):
            robot = self.robots[index]
            with self.lock:  # the physics thread applies it between two mocap frames
                robot.damage = damage_of(
                    change.get("motor_gains", robot.damage.motor_gains),
                    change.get("floor_friction", robot.damage.floor_friction),
                )
            self.get_logger().warning(f"{robot.label}robot damage now: {robot.damage.describe()}")

    def on_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Runtime fault injection (e.g. `ros2 param set /sim_lab occluded_bodies [strut_2]`)."""
        fault_names = {
            "occluded_bodies", "absent_struts", "ignore_writes_struts", "frame_drop_probability",
            "qtm_measuring", "drop_link", "qtm_restart",
        }  # fmt: skip
        damage_names = set(self.damage_params) or {"motor_gains", "floor_friction"}
        others = [p.name for p in params if p.name not in fault_names | damage_names]
        if others:
            hint = ""
            if self.damage_params and {"motor_gains", "floor_friction"} & set(others):
                hint = " (a fleet's robots are damaged each on its own: robot_<i>.motor_gains, "
                hint += "robot_<i>.floor_friction)"
            return SetParametersResult(
                successful=False,
                reason=f"only fault parameters can change at runtime: {others}{hint}",
            )
        for p in params:
            if p.name in ("drop_link",) and p.value and p.value not in self.strut_names:
                return SetParametersResult(
                    successful=False, reason=f"unknown strut {p.value!r}; have {self.strut_names}"
                )
            if p.name in damage_names:
                index, key = self.damage_params.get(p.name, (0, p.name))
                damage = self.robots[index].damage
                try:
                    damage_of(
                        p.value if key == "motor_gains" else damage.motor_gains,
                        p.value if key == "floor_friction" else damage.floor_friction,
                    )
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        self.apply_faults(params)
        return SetParametersResult(successful=True)

    # -- physics loop ------------------------------------------------------------------------
    def run(self) -> None:
        """Physics thread: run the lab loop; a failure after shutdown began is not an error."""
        name_os_thread()
        try:
            self.loop()
        except Exception as exc:
            if self.stop_event.is_set() or not self.context.ok():
                return
            self.get_logger().fatal(f"simulated lab stopped: {type(exc).__name__}: {exc}")
            raise

    def loop(self) -> None:
        """Step physics frame by frame; stream QTM frames, /clock and ground truth; pace to RTF.

        Every camera frame exists (frame numbers count at `qtm_frequency`), but the physics is
        only stepped up to a frame someone looks at: a frame a QTM client streams (a divided
        stream skips the others), a ground-truth frame, an arena check, or a motor command
        change (the owed steps are taken first, so a command acts at its frame's time exactly as
        with frame-by-frame stepping). Frames are handed to the QTM server in batches: flushed
        before every sleep (so real time sends each frame at its time) and at least every
        `batch_wall_period` of wall time when running flat out. Every robot's world runs on the
        one lab clock: a hold of any robot holds them all.
        """
        robots = self.robots
        r0 = robots[0]  # the one robot's: snapshots and resume (refused for a fleet)
        dt = r0.physics.timestep
        frame_period = 1.0 / self.frequency
        frame = self.first_frame  # 0, or after the snapshots of a resumed experiment
        sim_time = frame * frame_period  # lab clock (s); physics time restarts at each reset
        next_clock = sim_time
        next_clock_wall = 0.0
        for r in robots:
            r.frame = frame
            r.quiet_since = frame  # frame since which the motors are off
        # Every robot's scheduled start holds the whole lab until its drive begins (a start
        # given up, or a robot its planner calls idle, does not). A fleet's robot at its start
        # whose drive has not begun (idle, or resumed from a later lab time) waits there, its
        # world frozen and its last pose streamed, while the others run on; its drive starts on
        # its own frame count exactly one rest after its previous one. One robot never waits
        # alone (the lab holds instead: the same frames, bytes and stats as ever).
        freeze = len(robots) > 1
        settle_frames = self.settle_delay * self.frequency
        wall_start = time.monotonic() - (sim_time / self.rtf if self.rtf > 0 else 0.0)
        last_flush = wall_start
        qtm = self.qtm
        self.publish_clock(sim_time)
        # A schedule starts on a frame where the physics' steps per frame begin their pattern
        # (and, below, where every stream has a frame): two runs then step alike.
        step_period = lab_state.phase_period(self.frequency, dt, ())
        snapshot_end: float | None = None  # a drive ended then: snapshot at the next loop top
        # A hold at a time already passed (the driver's hold *now*, before a drive) lands on
        # the next frame every mocap stream carries, so a drive starts, and (its length a whole
        # number of streamed frames) ends, on a frame the graph sees, at any stream divisor.
        on_stream = True  # every QTM stream carried the current frame (or none streams)
        # The planner's schedule (deterministic mode): a drive starts at a robot's `start_frame`
        # at the earliest (`rest` after its previous drive's end); reaching it first, the lab
        # holds.
        while not self.stop_event.is_set():
            if snapshot_end is not None:  # the lab as it continues after a drive's end
                self.save_snapshot(lab_state.LabSnapshot(
                    end_time=snapshot_end, frame=frame, frequency=self.frequency,
                    phase_period=lab_state.phase_period(self.frequency, dt, qtm.divisors),
                    owed=r0.owed, applied=list(r0.applied),
                    quiet_frames=None if r0.quiet_since is None else frame - r0.quiet_since,
                    rest=r0.rest,
                    start_in=None if r0.start_frame is None else r0.start_frame - frame,
                    seed=r0.seed, reset_seed=r0.reset_seed, interventions=r0.interventions,
                    qtm_rng=qtm.rng_state(), physics=r0.physics.get_state()))  # fmt: skip
                snapshot_end = None
            for r in robots:
                request = r.rest_request
                if request is not None:
                    r.rest_request = None
                    r.rest, r.start_frame, r.reset_pending = max(0.0, request), None, request > 0
                    r.rest_frames = round(r.rest * self.frequency)
                    r.gate.reset()  # a new schedule (or none): not idle
            resume = self.resume
            if r0.reset_pending and resume is not None and abs(resume.rest - r0.rest) > 1e-9:
                self.get_logger().warning(
                    f"resume: the snapshot's rest {resume.rest:g} s is not the schedule's "
                    f"{r0.rest:g} s: the robot starts afresh instead"
                )
                resume = self.resume = None
            for r in robots:
                if r.reset_pending and resume is not None and r is r0:
                    if frame % resume.phase_period == resume.phase:  # where the snapshot was taken
                        r.reset_pending, self.resume = False, None
                        r.owed, r.applied, r.quiet_since, r.start_frame = self.restore(
                            resume, frame
                        )
                        self.publish_scheduled(r, frame, True)
                elif r.reset_pending and on_stream and r.frame % step_period == 0:
                    r.owed, r.quiet_since, r.reset_pending = 0, r.frame, False
                    self.start_schedule(r, sim_time)
                    r.start_frame = r.frame + r.rest_frames
                    self.publish_scheduled(r, frame, False)
            due: list[SimRobot] = []  # robots whose hold stops the lab at this frame
            starts: list[SimRobot] = []  # robots whose scheduled start is the next frame
            for r in robots:
                if r.gate.pending:  # its planner: idle, or a drive pending again
                    self.follow_gate(r, frame)
                if r.holds.pending:  # every message in order: a drive's end is never missed
                    self.follow_holds(r, frame, sim_time)
                if r.holds.until is not None:
                    # a hold-now on a frame every stream carries, not before a scheduled start
                    # (nor before the lab time its planner named)
                    if r.holds.due(frame, frame_period, r.frame, r.start_frame,
                                   on_stream and not r.reset_pending) and (
                        not r.holds.now or r.gate.allows_start(frame)
                    ):  # fmt: skip
                        due.append(r)
                elif (
                    r.start_frame is not None
                    and r.frame + 1 >= r.start_frame
                    and r.gate.holds_lab(frame)
                    and qtm.next_on_every_stream()
                ):  # the scheduled start is the next frame: hold before it until the drive begins
                    starts.append(r)
            for r in robots:
                if r not in starts:
                    r.start_watch = None  # not held at its start (any more): a new count next
            if due:
                qtm.flush()  # the graph sees every frame so far while the lab holds
                ends = [r for r in due if not r.holds.now]  # the others' drives begin here
                for r in due:
                    if r.holds.now:
                        r.holds.begin()
                        r.gate.begin()
                        r.start_frame = None
                self.hold(sim_time, due)  # the frame at `until` (or the current one) was the last
                for r in due:
                    # released at the drive's end (and maybe the next drive's hold-now already)
                    if self.follow_holds(r, frame, sim_time) and r in ends and r.rest and (
                        self.state_dir is not None
                    ):
                        snapshot_end = sim_time  # a drive that reached its end
            if starts:
                self.get_logger().debug(
                    f"scheduled start(s) at frame {frame + 1}: "
                    + ", ".join(r.layout.namespace or "robot" for r in starts)
                )
                qtm.flush()
                for r in self.hold_for_drive(sim_time, starts):
                    r.start_frame = None  # nobody drove: run on
                continue
            for r in robots:
                with self.lock:
                    wanted = (r.commanded[0], r.commanded[1], r.commanded[2])
                    damage = r.damage
                if damage != r.physics.damage:
                    r.physics.damage = damage
                if wanted != r.applied:
                    self.advance([r], sim_time)
                    r.physics.set_speeds(wanted)
                    r.applied = wanted
            moving: list[SimRobot] = []  # the robots whose world advances into the next frame
            for r in robots:
                if freeze and r.start_frame is not None and r.frame >= r.start_frame:
                    continue  # at its scheduled start, its drive not begun: it waits there
                f = r.frame
                r.owed += round((f + 1) * frame_period / dt) - round(f * frame_period / dt)
                r.frame += 1
                moving.append(r)
            frame += 1
            sim_time = frame * frame_period
            streamed = qtm.wants_next_frame()
            truth = frame % self.ground_truth_divisor == 0
            # Lab assistant: put a robot back when it left its arena and sits still.
            checks: list[SimRobot] = []
            for r in moving:
                if any(r.applied):
                    r.quiet_since = None
                elif r.quiet_since is None:
                    r.quiet_since = r.frame
                elif r.frame - r.quiet_since > settle_frames:  # in frames: exact at any lab time
                    checks.append(r)
                    r.quiet_since = r.frame
            if streamed or truth:
                self.advance(robots, sim_time)
            elif checks:
                self.advance(checks, sim_time)
            if streamed:
                qtm.publish_frame(
                    round(sim_time * 1e6),
                    [(r.place(b.position), b.rotation) for r in robots for b in self.tracked(r)],
                    flush=False,
                )
            else:
                qtm.skip_frame()
            on_stream = qtm.on_every_stream()
            if truth:
                now = time.monotonic()
                for r in robots:
                    bodies = self.tracked(r)  # always: one robot's tracking noise draws per call
                    if r.truth_listened(now):
                        self.publish_truth(r, sim_time, frame, bodies)
            if sim_time >= next_clock and (
                not self.clock_wall_period or time.monotonic() >= next_clock_wall
            ):
                self.publish_clock(sim_time)
                next_clock = sim_time + self.clock_period
                next_clock_wall = time.monotonic() + self.clock_wall_period
            for r in checks:
                centroid, _ = r.physics.robot_pose()
                if math.hypot(centroid[0], centroid[1]) > self.arena_radius:
                    r.interventions += 1
                    x, y = r.place(centroid)[:2]
                    text = (f"lab assistant: {r.layout.namespace or 'robot'} at ({x:.2f}, "
                            f"{y:.2f}) m left {'its' if r.layout.namespace else 'the'} arena: "
                            f"carried back to the start (human intervention "
                            f"{r.interventions})")  # fmt: skip
                    self.get_logger().info(text)
                    self.reset_robot(r)
                    r.pubs["interventions"].publish(String(data=text))
            now = time.monotonic()
            if now - last_flush >= self.batch_wall_period:
                qtm.flush()
                last_flush = now
            if self.max_mocap_lag > 0 and frame % 30 == 0:
                qtm.flush()
                self.wait_for_graph(sim_time)
            if self.rtf > 0:
                ahead = wall_start + sim_time / self.rtf - time.monotonic()
                if ahead > 0:
                    qtm.flush()
                    last_flush = now
                    time.sleep(ahead)
                elif ahead < -1.0:  # fell behind by more than a second: do not try to catch up
                    wall_start -= ahead
        qtm.flush()

    def follow_gate(self, r: SimRobot, frame: int) -> None:
        """Follow the robot's planner's idle/resume messages (a late resume is warned)."""
        late = r.gate.late
        kinds = r.gate.follow(frame, self.frequency)
        if r.gate.late > late:
            self.get_logger().warning(
                f"{r.label}its planner's resume came after the lab time it named (lab at "
                f"{frame / self.frequency:.4f} s): its next drive starts when its driver hands "
                f"over, on the lab clock later than in another run ({r.gate.late} so far)"
            )
        self.get_logger().debug(f"{r.label}planner {kinds} at frame {frame}: idle {r.gate.idle}, "
                                f"not before frame {r.gate.not_before}")  # fmt: skip

    def follow_holds(self, r: SimRobot, frame: int, sim_time: float) -> bool:
        """Follow the robot's new hold messages; True when its drive ended (next start set)."""
        ended, kinds = r.holds.follow(sim_time, frame)
        if "now" in kinds:
            r.gate.wake()  # a drive is under way whatever its planner said
        if ended:  # the next drive starts one rest after this end, on the robot's own frames
            r.start_frame = r.frame + r.rest_frames if r.rest else None
        elif r.holds.until is not None and not r.holds.now:  # a drive runs (even one unheld)
            r.start_frame = None
        self.get_logger().debug(
            f"{r.label}holds {kinds} at frame {frame} ({sim_time:.4f} s): hold "
            f"{r.holds.until} {'now' if r.holds.now else 'end'}, drive ended {ended}; start "
            f"frame {r.start_frame}"
        )
        return ended

    def tracked(self, robot: SimRobot) -> list[Any]:
        """A robot's tracked bodies at its current frame.

        One robot: as ever (its trial's tracking generator, a draw per call). A fleet: once per
        frame of the robot's own count, its tracking noise seeded by (reset seed, that frame), so
        a robot waiting at a scheduled start (its world frozen) streams the very pose it stopped
        at and its noise does not depend on how long it waited or which lab frames were looked at.
        """
        if len(self.robots) == 1:
            return robot.physics.tracked_bodies()
        if robot.bodies_frame != robot.frame:
            rng = np.random.default_rng([robot.reset_seed, robot.frame, 0x7AC4])
            robot.bodies = robot.physics.tracked_bodies(rng)
            robot.bodies_frame = robot.frame
        return robot.bodies

    def advance(self, robots: list[SimRobot], sim_time: float) -> None:
        """Take the owed physics steps of ``robots`` (a fault resets that robot).

        A fleet steps its worlds in threads when much is owed (MuJoCo releases the GIL); each
        world is its own, so the result is the same as one after the other.
        """
        todo = [r for r in robots if r.owed > 0]
        if not todo:
            return

        def step(r: SimRobot) -> PhysicsFault | None:
            try:
                r.physics.step(r.owed * r.physics.timestep)
            except PhysicsFault as exc:
                return exc
            return None

        if self.pool is not None and len(todo) > 1 and max(r.owed for r in todo) >= PARALLEL_STEPS:
            faults = list(self.pool.map(step, todo))
        else:
            faults = [step(r) for r in todo]
        for r, exc in zip(todo, faults, strict=True):
            r.owed = 0
            if exc is not None:
                self.fault(r, f"physics fault at t={sim_time:.3f} s: {exc}; robot reset")
                self.reset_robot(r)

    def find_snapshot(self, end_time: float) -> lab_state.LabSnapshot | None:
        """The snapshot of the drive that ended at ``end_time`` (None, warned, if unusable)."""
        why = ""
        try:
            if self.state_dir is None:
                raise FileNotFoundError("no state_dir")
            snapshot = lab_state.find(self.state_dir, end_time)
            for key, mine in (("config", repr(self.physics.config)),
                              ("noise", repr(self.physics.noise))):  # fmt: skip
                if snapshot.physics.get(key) != mine:
                    raise ValueError(f"the snapshot is of another robot {key}")
        except (FileNotFoundError, ValueError) as exc:
            why = str(exc)
        if why:
            self.get_logger().warning(
                f"resume: {why}; the simulated lab starts afresh (robot at its start pose): the "
                "trials from here are not those of an uninterrupted run"
            )
            return None
        self.get_logger().info(
            f"resume: continuing from the lab's snapshot of the drive that ended at "
            f"t={snapshot.end_time:.3f} s (frame {snapshot.frame}) when the schedule begins; "
            f"lab clock from t={self.first_frame / self.frequency:.3f} s"
        )
        return snapshot

    def save_snapshot(self, snapshot: lab_state.LabSnapshot) -> None:
        """Write the snapshot into state_dir (an error is logged once, the lab runs on)."""
        assert self.state_dir is not None
        try:
            lab_state.save(self.state_dir, snapshot, self.state_keep)
            self.snapshots += 1
        except OSError as exc:
            if self.snapshots >= 0:
                self.get_logger().error(f"cannot write the lab snapshot: {exc}")
            self.snapshots = -1_000_000_000  # logged once; the count shows it failed

    def restore(
        self, snapshot: lab_state.LabSnapshot, frame: int
    ) -> tuple[int, tuple[int, int, int], int | None, int | None]:
        """Continue the one robot from ``snapshot`` at ``frame`` (of its phase).

        Returns the loop's owed steps, applied commands, quiet-since frame and next start.
        """
        robot = self.robots[0]
        robot.physics.set_state(snapshot.physics)
        with self.lock:
            robot.damage = robot.physics.damage
        self.qtm.set_rng_state(snapshot.qtm_rng)
        robot.seed, robot.reset_seed = snapshot.seed, snapshot.reset_seed
        robot.interventions = snapshot.interventions
        a = snapshot.applied
        start = "when it comes" if snapshot.start_in is None else (
            f"at t={(frame + snapshot.start_in) / self.frequency:.3f} s"
        )
        self.get_logger().info(
            f"resume: the robot as at the end of the drive at t={snapshot.end_time:.3f} s, from "
            f"t={frame / self.frequency:.3f} s; the next drive starts {start}"
        )
        return (
            snapshot.owed,
            (int(a[0]), int(a[1]), int(a[2])),
            None if snapshot.quiet_frames is None else frame - int(snapshot.quiet_frames),
            None if snapshot.start_in is None else frame + snapshot.start_in,
        )

    def publish_scheduled(self, robot: SimRobot, frame: int, restored: bool) -> None:
        """Tell the robot's planner how its schedule began (SCHEDULED_TOPIC, JSON; lab s).

        ``start``: the lab time of its next scheduled start (its own frames ahead of the lab's).
        """
        start = None if robot.start_frame is None else (
            (frame + robot.start_frame - robot.frame) / self.frequency
        )
        robot.pubs["scheduled"].publish(String(data=json.dumps({
            "rest": robot.rest, "restored": restored, "start": start})))  # fmt: skip

    def start_schedule(self, robot: SimRobot, sim_time: float) -> None:
        """A new schedule: the robot back at its start pose (seed), as at the lab's start."""
        robot.reset_seed = robot.seed
        robot.physics.reset(robot.seed)
        robot.bodies_frame = -1
        with self.lock:
            robot.physics.set_speeds(tuple(robot.commanded))
        self.get_logger().info(
            f"{robot.label}deterministic schedule from t={sim_time:.3f} s: robot at its start "
            "pose, drives start exactly one rest after the previous drive's end"
        )

    def reset_robot(self, robot: SimRobot) -> None:
        """Put the robot back at the origin of its arena (seeded: runs stay reproducible)."""
        robot.reset_seed += 1
        robot.physics.reset(robot.reset_seed)
        robot.bodies_frame = -1
        with self.lock:
            robot.physics.set_speeds(tuple(robot.commanded))

    def fault(self, robot: SimRobot, text: str) -> None:
        """Report a physics fault of a robot on its faults topic and the log."""
        text = robot.label + text
        self.get_logger().error(text)
        robot.pubs["faults"].publish(String(data=text))

    def publish_clock(self, sim_time: float) -> None:
        """Publish /clock."""
        self.clock_pub.publish(Clock(clock=seconds_to_msg(sim_time)))

    def publish_truth(self, robot: SimRobot, sim_time: float, frame: int, bodies: list[Any]
                      ) -> None:  # fmt: skip
        """Ground truth of a robot in the mocap frame: its struts (QTM names) and its pose.

        The pose is the centroid of its tracked struts and the reference strut's yaw.
        """
        stamp = seconds_to_msg(sim_time)
        msg = RigidBodyArray()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        msg.frame_number = frame
        msg.qtm_timestamp_us = round(sim_time * 1e6)
        for name, b in zip(robot.layout.bodies, bodies, strict=True):
            body = RigidBody(name=name, tracked=True, residual=0.0)
            body.pose.position.x, body.pose.position.y, body.pose.position.z = (
                float(v) for v in robot.place(b.position)
            )
            q = rotation_to_quaternion(b.rotation)
            o = body.pose.orientation
            o.x, o.y, o.z, o.w = q
            msg.bodies.append(body)
        robot.pubs["truth"].publish(msg)
        centroid, yaw = robot.physics.robot_pose()
        pose = PoseStamped()
        pose.header.stamp = stamp
        pose.header.frame_id = self.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (
            float(v) for v in robot.place(centroid)
        )
        pose.pose.orientation.z = math.sin(yaw / 2)
        pose.pose.orientation.w = math.cos(yaw / 2)
        robot.pubs["pose"].publish(pose)

    def close(self) -> None:
        """Stop the physics thread and every server and child process of the lab."""
        self.stop_event.set()
        if self.thread.is_alive():
            self.thread.join(timeout=5)
        with contextlib.suppress(Exception):  # the physics thread (its only user) has stopped
            self.pacing_node.destroy_node()
        if self.pool is not None:
            self.pool.shutdown(wait=False)
        for stop in (self.ble.stop, self.qtm.stop, self.dbus.stop):
            try:
                stop()
            except Exception as exc:  # keep stopping the rest
                self.get_logger().error(f"stopping {stop}: {exc}")
        with contextlib.suppress(Exception):  # diagnostics only, after everything stopped
            p = self.pauses
            self.get_logger().info(
                f"physics thread: held {p['hold'].total:.1f} wall s by the driver's lockstep, "
                f"{p['start hold'].total:.1f} wall s at scheduled drive starts, "
                f"waited {p['pacing wait'].total:.1f} wall s for the graph's mocap stream "
                "(max_mocap_lag); longest pause (wall s): "
                + ", ".join(f"{kind} {v.longest:.3f}" for kind, v in p.items())
                + f"; {self.pacing_gave_up} pacing wait(s) ended by a quiet stream; "
                f"{self.start_gave_up} scheduled start(s) given up, "
                f"{self.start_superseded} superseded by a new planner; "
                f"{self.snapshots} lab snapshot(s)"
            )
        if self.stats_file:
            try:
                Path(self.stats_file).parent.mkdir(parents=True, exist_ok=True)
                Path(self.stats_file).write_text(json.dumps(self.stats(), indent=1))
            except OSError as exc:
                self.get_logger().error(f"cannot write {self.stats_file}: {exc}")

    def stats(self) -> dict[str, Any]:
        """The pauses of the physics (wall s) by kind, and the lab's counters."""
        return {
            "pauses": {kind: v.as_dict() for kind, v in self.pauses.items()},
            "pacing_gave_up": self.pacing_gave_up, "start_gave_up": self.start_gave_up,
            "start_superseded": self.start_superseded,
            "late_resumes": sum(r.gate.late for r in self.robots),
            "clock_repeats": self.clock_repeats,
            "snapshots": self.snapshots,
            "interventions": sum(r.interventions for r in self.robots),
            "qtm_frames_published": self.qtm.frames_published,
            **({"robots": {r.layout.namespace: {"interventions": r.interventions}
                           for r in self.robots}} if len(self.robots) > 1 else {}),
        }  # fmt: skip


def main(args: list[str] | None = None) -> None:
    """Run the simulated lab until SIGINT/SIGTERM; every child process is stopped on exit."""
    stop = install_stop_handlers()  # before rclpy.init: a signal from now on is a clean stop
    init_without_signal_handlers(args)
    node: SimLabNode | None = None
    executor: Executor | None = None
    code = 0
    try:  # one try: a signal between start-up and spin must still close the lab's servers
        node = SimLabNode(stop)
        executor = make_executor()
        executor.add_node(node)
        spin_until_stopped(executor, stop)
    except (StartupInterrupted, KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"sim_lab: cannot start: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            node.close()
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        raise SystemExit(code)


if __name__ == "__main__":
    main()
