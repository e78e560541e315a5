"""`map_elites` node: the planner, a thin ROS shell over :class:`tensegrity_qd.lab.ExperimentRunner`.

It implements the runner's :class:`~tensegrity_qd.lab.Lab` port over the graph (:class:`GraphLab`): drive =
``/motors/drive`` action, measure = ``/behavior/compute``, recording = ``/recorder/trial``,
faults = ``/sim/faults``, clock = the ROS clock (sim time under use_sim_time). It publishes every
trial record (``/qd/trial``) and the archive statistics (``/qd/archive_status``), and serves
``/qd/query``. Protocol parameters map onto the scheduler config (``emitter`` picks the MAP-Elites
emitter, ``emitter_options`` its JSON options).

Several robots (``robots``: their namespaces, or ``fleet_file``: a fleet file,
:mod:`tensegrity_qd.lab.fleet`): one :class:`RobotClient` per namespace (``/robot_1/motors/drive``,
...) and a :class:`tensegrity_qd.lab.FleetRunner` running every robot's trial at once over one
shared archive per arm. Neither set: the one robot at the root, exactly as before.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import DurabilityPolicy, QoSProfile

from tensegrity_msgs.msg import ArchiveStatus, TrialRecord
from tensegrity_msgs.srv import QueryArchive
from tensegrity_qd.core import (
    ExperimentConfig,
    GridSpec,
    RepeatabilityConfig,
    Scheduler,
    TrialOutcome,
    TrialRecordData,
    TrialSpec,
    make_config,
)
from tensegrity_qd.io import ConfigurationError
from tensegrity_qd.io.ros_messages import elite_to_msg, record_to_msg, status_to_msg
from tensegrity_qd.lab import ExperimentRunner, FleetRunner, LabStopped
from tensegrity_qd.lab.fleet import FleetError, load_fleet, normalise_namespace
from tensegrity_qd.nodes.common import run_node
from tensegrity_qd.nodes.graph_lab import GraphLab, RobotClient

REPEAT = RepeatabilityConfig
JOIN_PREFLIGHT_S = 10.0  # wall s a joining robot's pre-flight may take (allow_join)
#: re-centring parameters (tensegrity_nav.recentre.RecentringSettings) and their defaults
RECENTRE_PARAMETERS: dict[str, Any] = {
    "arena_radius": 1.0, "arena_centre": [0.0, 0.0], "recentre_radius": 0.7,
    "recentre_tolerance": 0.25, "recentre_max_steps": 6, "recentre_min_elites": 5,
}  # fmt: skip


def make_recentring(values: dict[str, Any]) -> Any:
    """The navigator core's re-centring policy from the parameters (ConfigurationError names it).

    tensegrity_nav depends on tensegrity_qd (its repertoire is an experiment's archive), so the
    planner imports it only when re-centring is on.
    """
    try:
        from tensegrity_nav.recentre import Recentring, RecentringSettings
    except ImportError as exc:
        raise ConfigurationError(
            f"recentre needs the tensegrity_nav package (the navigator core): {exc}; "
            "install it or set recentre:=false"
        ) from exc
    try:
        centre = [float(v) for v in values["arena_centre"]]
        if len(centre) != 2:
            raise ValueError(f"arena_centre needs [x, y] in m, got {values['arena_centre']!r}")
        settings = RecentringSettings(
            arena_radius=float(values["arena_radius"]), centre_x=centre[0], centre_y=centre[1],
            edge_radius=float(values["recentre_radius"]),
            tolerance=float(values["recentre_tolerance"]),
            max_steps=int(values["recentre_max_steps"]),
            min_elites=int(values["recentre_min_elites"]),
        )  # fmt: skip
    except (ValueError, TypeError) as exc:
        raise ConfigurationError(str(exc)) from exc
    return Recentring(settings)


def _protocol_parameters() -> dict[str, Any]:
    e = ExperimentConfig()
    return {
        "protocol": e.protocol, "n_shared": e.n_shared, "n_arm": e.n_arm, "sigma": e.sigma,
        "threshold": e.threshold, "duration": e.duration, "cooldown": e.cooldown, "seed": e.seed,
        "interleave_arms": e.interleave_arms, "max_retries": e.max_retries, "emitter": e.emitter,
        "archive": e.archive, "reeval_k": e.reeval_k, "reeval_budget": e.reeval_budget,
        "max_trials": e.max_trials, "n_sets": REPEAT.n_sets, "repeats": REPEAT.repeats,
    }  # fmt: skip


def fleet_namespaces(robots: Any, fleet_file: str) -> dict[str, tuple[float, float] | None]:
    """The fleet's namespaces from ``robots`` (list or comma-separated) or ``fleet_file``.

    Each with its arena centre when the fleet file names one (None: the ``arena_centre``
    parameter's). {} = one robot at the root (today's graph). ConfigurationError names a bad or
    repeated name.
    """
    if isinstance(robots, str):
        robots = [r for r in robots.split(",") if r.strip()]
    names = [str(r).strip() for r in (robots or [])]
    if names and fleet_file:
        raise ConfigurationError("set robots or fleet_file, not both")
    try:
        if fleet_file:
            return {r.namespace: getattr(r, "arena_centre", None) for r in load_fleet(fleet_file).robots}
        spaces = [normalise_namespace(n, f"robots[{i}]") for i, n in enumerate(names)]
    except FleetError as exc:
        raise ConfigurationError(str(exc)) from exc
    twice = sorted({n for n in spaces if spaces.count(n) > 1})
    if twice:
        raise ConfigurationError(f"robots: namespace {twice[0]} named twice")
    return dict.fromkeys(spaces)


class MapElitesNode(GraphLab):
    """The planner: parameters -> runner; the Lab port (:class:`GraphLab`); records; queries."""

    def __init__(self) -> None:
        super().__init__("map_elites")
        d, grid = self.declare_parameter, GridSpec()
        values = {k: d(k, v).value for k, v in _protocol_parameters().items()}
        values["durations"] = list(d("durations", [5.0, 10.0, 15.0],
                                     ParameterDescriptor(dynamic_typing=True)).value)  # fmt: skip
        # '' (not an unset typed parameter: rclpy's get_parameters answers nothing at all for a
        # node holding one, so `ros2 param dump /map_elites` printed {}); a flat int list sets it
        sets = d("parameter_sets", "", ParameterDescriptor(dynamic_typing=True)).value
        values["parameter_sets"] = None if sets in ("", None) else list(sets)
        options = str(d("emitter_options", "").value)
        archive_options = str(d("archive_options", "").value)
        bins, lower = list(d("grid_bins", list(grid.bins)).value), d("grid_lower", list(grid.lower))
        upper, mode = d("grid_upper", list(grid.upper)), d("fitness_mode", grid.fitness_mode)
        results_dir = Path(d("results_dir", "results").value).expanduser()
        experiment_id = str(d("experiment_id", "").value)
        self.exit_when_done = bool(d("exit_when_done", True).value)
        # Several robots: their namespaces (or a fleet file naming them); none: one at the root
        robots = d("robots", "", ParameterDescriptor(dynamic_typing=True)).value
        fleet_file = str(d("fleet_file", "").value)
        # a fleet's robot not up at the start, or lost and up again, joins the dispatch (off: a
        # robot that does not come up is an error before any motor turns; a lost one stays out)
        self.allow_join = bool(d("allow_join", False).value)
        archive_scope = str(d("archive_scope", "shared").value)  # a fleet's: shared | per_robot
        lab_args = (bool(d("record", True).value), float(d("server_timeout", 60.0).value),
                    float(d("drive_timeout_margin", 60.0).value))  # fmt: skip
        # Deterministic mode against the simulated lab (runner.py): drive starts on its schedule.
        lab_schedule = bool(d("lab_schedule", False).value)
        yaw_reference = str(d("yaw_reference", "strut_1").value)
        bodies = tuple(str(b) for b in d("bodies", ["strut_1", "strut_2", "strut_3"]).value)
        # Re-centring (tensegrity_nav.recentre): walk the robot back from the arena's edge before
        # a trial instead of a person carrying it (off: the paper's behaviour).
        recentre = bool(d("recentre", True).value)
        recentre_values = {k: d(k, v).value for k, v in RECENTRE_PARAMETERS.items()}
        self._check_unknown_parameters()
        namespaces = fleet_namespaces(robots, fleet_file)
        use_sim_time = bool(self.get_parameter("use_sim_time").value)
        if namespaces:  # the planner itself is no robot's client
            self.record, self.experiment_id = lab_args[0], ""
            self.stop_event = threading.Event()
        else:
            self.setup_lab(*lab_args)
        #: robot name -> its client (a fleet); empty: this node is the one robot's client
        self.robot_clients: dict[str, RobotClient] = {}
        centres: dict[str, tuple[float, float]] = {}  # robot -> its arena centre (a fleet file's)
        for ns, centre in namespaces.items():
            client = RobotClient(ns, self.get_name(), use_sim_time, *lab_args)
            client.stop_event = self.stop_event  # one stop for every robot
            self.robot_clients[ns.lstrip("/")] = client
            if centre is not None:
                centres[ns.lstrip("/")] = centre
        self.child_nodes = list(self.robot_clients.values())
        try:
            values["grid"] = GridSpec(tuple(bins), tuple(lower.value), tuple(upper.value), mode.value)
            if values["protocol"] != REPEAT.protocol:
                values["emitter_options"] = json.loads(options) if options.strip() else {}
                values["archive_options"] = (
                    json.loads(archive_options) if archive_options.strip() else {}
                )
            config = make_config(values)
        except (ValueError, TypeError) as exc:
            raise ConfigurationError(str(exc)) from exc
        recentring = make_recentring(recentre_values) if recentre else None
        extra = {"results_dir": str(results_dir), "record": self.record,
                 "yaw_reference": yaw_reference, "recentre": recentre,
                 "use_sim_time": use_sim_time}  # fmt: skip
        if namespaces:
            extra.update(archive_scope=archive_scope, allow_join=self.allow_join)
        self.runner: ExperimentRunner | FleetRunner
        if self.robot_clients:
            for client in self.robot_clients.values():
                if recentring is not None:
                    client.track_pose(bodies, yaw_reference)
            self.runner = FleetRunner(
                self.robot_clients, config, results_dir, experiment_id, self.record, extra,
                self.get_logger(), self.publish_record, lab_schedule=lab_schedule,
                recentring=(lambda robot: make_recentring(
                    {**recentre_values, **({"arena_centre": list(centres[robot])}
                                           if centres.get(robot) is not None else {})}))
                if recentre else None,
                on_recentre=self.publish_recentre, archive_scope=archive_scope,
                joinable=self.robot_up if self.allow_join else None,
                join_timeout=lab_args[1])  # fmt: skip
        else:
            if recentring is not None:
                self.track_pose(bodies, yaw_reference)
            self.runner = ExperimentRunner(self, config, results_dir, experiment_id, self.record,
                                           extra, self.get_logger(), self.publish_record,
                                           lab_schedule=lab_schedule, recentring=recentring,
                                           on_recentre=self.publish_recentre)  # fmt: skip
        self.experiment_id = self.runner.experiment.experiment_id
        for client in self.robot_clients.values():
            client.experiment_id = self.experiment_id
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.trial_pub = self.create_publisher(TrialRecord, "/qd/trial", latched)
        # A fleet: each robot's records also on its relative qd/trial (/robot_1/qd/trial), for
        # the picture of its own archive (viz_publisher archive_image own, archive_scope per_robot)
        self.robot_trial_pubs = {robot: client.create_publisher(TrialRecord, "qd/trial", latched)
                                 for robot, client in self.robot_clients.items()}  # fmt: skip
        self.status_pub = self.create_publisher(ArchiveStatus, "/qd/archive_status", latched)
        self.create_service(QueryArchive, "/qd/query", self.on_query)
        # A fleet: each robot's own query (/robot_1/qd/query): under archive_scope per_robot its
        # own archive, else the shared one (/qd/query answers from every trial pooled)
        for robot, client in self.robot_clients.items():
            client.create_service(QueryArchive, "qd/query",
                                  lambda req, resp, robot=robot: self.on_query(req, resp, robot))  # fmt: skip

    def _check_unknown_parameters(self) -> None:
        declared = set(self._parameters) - {"use_sim_time"}
        unknown = sorted(set(getattr(self, "_parameter_overrides", {})) - declared - {"use_sim_time"})
        if unknown:
            raise ConfigurationError(f"unknown parameter(s) {unknown}; known: {sorted(declared)}")

    def on_query(self, request: Any, response: Any, robot: str = "") -> Any:
        """Elite of a bin, or the elite nearest to a behavior (``robot``: from its archives)."""
        if isinstance(self.runner, FleetRunner):
            with self.runner.lock:  # the robots tell meanwhile
                archives = (self.runner.dispatcher.robot_archives(robot) if robot
                            else self.runner.experiment.archives)  # fmt: skip
                return self._query(request, response, archives)
        return self._query(request, response, self.runner.experiment.archives)

    def _query(self, request: Any, response: Any, archives: dict[str, Any]) -> Any:
        arm = request.arm or ("map_elites" if "map_elites" in archives else next(iter(archives)))
        archive, elite = archives.get(arm), None
        try:
            if archive is None:
                raise ValueError(f"unknown arm {arm!r}; have {list(archives)}")
            if request.query == QueryArchive.Request.QUERY_BIN:
                elite = archive.elite(tuple(int(v) for v in request.bin_index))
            elif request.query == QueryArchive.Request.QUERY_NEAREST:
                elite = archive.nearest(request.dx, request.dy, request.dpsi)
            else:
                raise ValueError(f"unknown query {request.query}")
        except (ValueError, IndexError) as exc:
            response.found, response.message = False, str(exc)
            return response
        response.found, response.message = elite is not None, "" if elite else f"no elite ({arm} archive)"
        if elite is not None:
            response.elite = elite_to_msg(elite)
        return response

    def publish_record(self, record: TrialRecordData, exp: Scheduler) -> None:
        """Publish the trial record and every arm's archive statistics."""
        now = self.get_clock().now().to_msg()
        msg = record_to_msg(record, now)
        self.trial_pub.publish(msg)
        robot_pub = self.robot_trial_pubs.get(record.robot)
        if robot_pub is not None:
            robot_pub.publish(msg)
        for arm, archive in exp.archives.items():
            self.status_pub.publish(status_to_msg(exp.experiment_id, arm, archive, now))

    def publish_recentre(self, spec: TrialSpec, outcome: TrialOutcome) -> None:
        """A re-centring step's record on /qd/trial (phase ``recentre``: no trial, no bin)."""
        now = self.get_clock().now().to_msg()
        o = outcome
        record = TrialRecordData(
            self.experiment_id, spec.trial_id, self.runner.experiment.config.protocol,
            spec.phase, spec.arm, spec.parameters, spec.duration, int(o.status), o.status_detail,
            o.dx, o.dy, o.dpsi, o.tracking_quality, o.frames, o.dropped_frames,
            motors_on=o.motors_on, motors_off=o.motors_off, slot=-1,
            first_frame=o.first_frame, last_frame=o.last_frame,
        )  # fmt: skip
        self.trial_pub.publish(record_to_msg(record, now))

    def robot_up(self, robot: str) -> str:
        """A robot's pre-flight now ("" when it passes, else why not): may it join (allow_join)."""
        client = self.robot_clients[robot]
        failed = client.failed_part()
        if failed:
            return failed
        try:
            client.wait_for_servers(JOIN_PREFLIGHT_S)
        except TimeoutError as exc:
            return str(exc)
        return ""

    def wait_for_robots(self) -> dict[str, str]:
        """Every robot's pre-flight at once; RuntimeError naming each robot that did not come up.

        Nothing is driven before every robot is up; with ``allow_join`` the robots that did not
        come up are returned (robot -> why) and the others start (none up: the error).
        """
        failed: dict[str, str] = {}

        def check(robot: str, client: RobotClient) -> None:
            try:
                client.wait_for_servers()
            except TimeoutError as exc:
                failed[robot] = str(exc)

        threads = [threading.Thread(target=check, args=item, daemon=True)
                   for item in self.robot_clients.items()]  # fmt: skip
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if self.stop_event.is_set():
            raise LabStopped()
        if failed and self.allow_join and len(failed) < len(self.robot_clients):
            for robot, why in sorted(failed.items()):
                self.get_logger().warning(f"robot {robot} (/{robot}) did not come up: {why}; "
                                          "starting without it: it joins when its nodes are "
                                          "up (allow_join)")  # fmt: skip
            return {robot: f"did not come up: {why}" for robot, why in failed.items()}
        if failed:
            raise RuntimeError("; ".join(f"robot {r} (/{r}) did not come up: {why}"
                                         for r, why in sorted(failed.items())) + "; no motor was driven")  # fmt: skip
        return {}

    def work(self) -> None:
        """The experiment thread: pre-flight, run, wait for the last bag, stay up if asked."""
        try:
            absent: dict[str, str] = {}
            if self.robot_clients:
                absent = self.wait_for_robots()
            else:
                self.wait_for_servers()
            if isinstance(self.runner, FleetRunner):
                finished = self.runner.run(self.stop_event.is_set, absent)
            else:
                finished = self.runner.run(self.stop_event.is_set)
            labs: list[GraphLab] = [*self.robot_clients.values()] or [self]
            for lab in labs:
                lab.flush_recording(5.0 if self.stop_event.is_set() else 30.0)
        except LabStopped as exc:
            self.get_logger().info(f"stopped before the experiment started: {exc.cause}")
            return
        except Exception as exc:
            self.get_logger().error(f"experiment stopped: {type(exc).__name__}: {exc}")
            raise
        if not finished and not self.stop_event.is_set():  # a part failed: not a clean exit
            self.get_logger().error(f"experiment stopped: {self.runner.stop_cause}")
            raise RuntimeError(self.runner.stop_cause)
        while not self.exit_when_done and not self.stop_event.is_set():
            time.sleep(0.2)


def main(args: list[str] | None = None) -> None:
    """Run the planner; exits when the experiment is done (exit_when_done) or on SIGINT/SIGTERM."""
    run_node("map_elites", MapElitesNode, args, work=MapElitesNode.work,
             on_stop=lambda node: node.stop_event.set())  # fmt: skip


if __name__ == "__main__":
    main()
