"""Launch-file support (full ROS 2 installs with ``launch`` / ``launch_ros``): an orderly end.

``ros2 launch`` ends a graph by signalling every process at once; the simulated struts then
vanish with ``sim_lab`` while the driver is still confirming its motors at 0. :func:`ordered_end`
gives a launch the order ``demo`` keeps (``graph.GraphRunner.stop``): when the planner exits
(or any node dies) the planner is stopped first (it cancels a drive and records the trial as
aborted), then every other node (the driver confirms each motor at 0, the recorder closes its
bag), then the lab, and only then does the launch end. A planner or node that failed makes
``ros2 launch`` exit non-zero after that same orderly stop. On SIGINT to ``ros2 launch`` (Ctrl-C)
launch itself signals every process at once; each node then makes itself safe on its own.

Only this module imports ``launch`` (it has no wheel; the launch files run on full installs and
in the tests that install the real command line from ``../shared/ros2cli``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from launch import LaunchContext
from launch.action import Action
from launch.actions import EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit, OnProcessStart, OnShutdown
from launch.events import Shutdown, matches_action
from launch.events.process import ProcessExited, ProcessStarted, ShutdownProcess


class GraphFailed(RuntimeError):
    """A node of the graph failed; raised at the end so that ``ros2 launch`` exits 1."""


@dataclass
class _End:
    """One graph's end: which nodes run, the phase (run, planner, peers, lab, done), failures."""

    planner: Action
    peers: list[Action]
    lab: Action | None
    names: dict[int, str] = field(default_factory=dict)
    running: set[int] = field(default_factory=set)
    phase: str = "run"
    failures: list[str] = field(default_factory=list)
    robots: set[int] = field(default_factory=set)  # a fleet's robot nodes: one exiting is no end

    def _name(self, action: Action) -> str:
        return self.names.get(id(action), "?")

    def _runs(self, action: Action | None) -> bool:
        return action is not None and id(action) in self.running

    def started(self, event: ProcessStarted, _context: LaunchContext) -> None:
        """A node's process started."""
        self.running.add(id(event.action))
        self.names[id(event.action)] = str(event.process_name).rsplit("-", 1)[0]

    def exited(self, event: ProcessExited, _context: LaunchContext) -> list[Action]:
        """A node's process exited: the planner ends the run; any other node stops it."""
        action, code = event.action, int(event.returncode)
        self.running.discard(id(action))
        name = self._name(action)
        if self.phase == "run" and id(action) in self.robots:  # the planner goes on without it
            return [LogInfo(msg=f"{name} exited with code {code}: the other robots go on")]
        if self.phase == "run":
            self.phase = "planner"
            if action is self.planner:
                if code != 0:
                    self.failures.append(f"{name} exited with code {code}")
                return self._step()
            self.failures.append(f"{name} exited with code {code} while the graph ran")
            return [LogInfo(msg=f"{name} exited: stopping the graph, the planner first"),
                    *self._stop([self.planner]), *self._step()]  # fmt: skip
        if self.phase == "interrupted":
            return []
        if code != 0 and self.phase != "done":
            self.failures.append(f"{name} exited with code {code} when stopped")
        return self._step()

    def interrupted(self, event: Shutdown, _context: LaunchContext) -> list[Action]:
        """SIGINT/SIGTERM to `ros2 launch`: launch itself signals every process at once.

        Nothing is added then (a second SIGINT kills a node that is still stopping): each node
        makes itself safe on its own SIGINT (the planner cancels its drive and records the
        trial aborted, the driver stops every motor), as on Ctrl-C in a terminal.
        """
        if self.phase == "run":
            self.phase = "interrupted"
        return []

    def _stop(self, actions: Sequence[Action]) -> list[Action]:
        """SIGINT, then SIGTERM and SIGKILL after each node's timeouts, to the running ones."""
        return [EmitEvent(event=ShutdownProcess(process_matcher=matches_action(a)))
                for a in actions if self._runs(a)]  # fmt: skip

    def _step(self) -> list[Action]:
        if self.phase == "planner" and not self._runs(self.planner):
            self.phase = "peers"
            peers = [a for a in self.peers if self._runs(a)]
            if peers:
                names = ", ".join(self._name(a) for a in peers)
                return [LogInfo(msg=f"planner done: stopping {names} (the lab last)"),
                        *self._stop(peers)]  # fmt: skip
        if self.phase == "peers" and not any(self._runs(a) for a in self.peers):
            self.phase = "lab"
            if self._runs(self.lab):
                return [LogInfo(msg="every node stopped: stopping the lab"),
                        *self._stop([self.lab] if self.lab is not None else [])]  # fmt: skip
        if self.phase == "lab" and not self._runs(self.lab):
            self.phase = "done"
            return [OpaqueFunction(function=self._finish)]
        return []

    def _finish(self, _context: LaunchContext) -> list[Action]:
        if self.failures:
            raise GraphFailed("; ".join(self.failures))
        return [EmitEvent(event=Shutdown(reason="the graph ended in order"))]


def ordered_end(planner: Action, peers: Sequence[Action], lab: Action | None = None,
                robots: Sequence[Action] = ()) -> list[Any]:  # fmt: skip
    """Event handlers that end the graph in order when the planner exits or any node dies.

    ``robots``: peers that are one robot's of a fleet: one exiting does not end the graph (the
    planner records that robot's trial aborted and goes on with the others).
    """
    end = _End(planner, list(peers), lab, robots={id(a) for a in robots})
    everyone = [planner, *peers, *([lab] if lab is not None else [])]
    handlers: list[Any] = []
    for action in everyone:
        handlers.append(RegisterEventHandler(OnProcessStart(target_action=action, on_start=end.started)))
        handlers.append(RegisterEventHandler(OnProcessExit(target_action=action, on_exit=end.exited)))
    handlers.append(RegisterEventHandler(OnShutdown(on_shutdown=end.interrupted)))
    return handlers


# ------------------------------------------------------------------ launch arguments, checked
class LaunchArgumentError(ValueError):
    """A launch argument is invalid: raised before any node starts (``ros2 launch`` exits 1)."""


def argument(context: LaunchContext, name: str) -> str:
    """The value of launch argument ``name``."""
    from launch.substitutions import LaunchConfiguration

    return str(LaunchConfiguration(name).perform(context)).strip()


def checked(name: str, value: str, parse: Any) -> Any:
    """``parse(value)`` (one of demo's flag checks), a LaunchArgumentError naming ``name``."""
    try:
        return parse(value)
    except Exception as exc:  # ValueError, argparse.ArgumentTypeError
        raise LaunchArgumentError(f"{name}:={value!r}: {exc}") from None


def boolean(text: str) -> bool:
    """A launch boolean: true/false (also 1/0, yes/no)."""
    low = text.lower()
    if low in ("true", "1", "yes", "on"):
        return True
    if low in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def planner_overrides(values: dict[str, Any]) -> dict[str, Any]:
    """Check the planner's protocol parameters exactly as the planner does (its messages).

    ``values``: planner parameter -> value (protocol, n_shared, n_arm, emitter, ...). Returns the
    same mapping with ``emitter_options`` as the JSON text the node takes.
    """
    import json

    from tensegrity_qd.core import make_config

    options = values.get("emitter_options", "")
    try:
        parsed = json.loads(options) if str(options).strip() else {}
    except ValueError as exc:
        raise LaunchArgumentError(f"emitter_options:={options!r}: not JSON ({exc})") from None
    if not isinstance(parsed, dict):
        raise LaunchArgumentError(f"emitter_options:={options!r}: expected a JSON object like '{{\"sigma\": 10}}'")
    trial = {k: v for k, v in values.items() if k not in ("results_dir", "experiment_id")}
    trial["emitter_options"] = parsed
    if trial.get("protocol") == "repeatability":
        trial.pop("emitter_options")
    try:
        make_config(trial)
    except (ValueError, TypeError) as exc:
        raise LaunchArgumentError(f"map_elites: {exc}") from None
    return dict(values, emitter_options=json.dumps(parsed))
