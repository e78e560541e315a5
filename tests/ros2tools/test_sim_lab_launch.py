"""`ros2 launch tensegrity_bringup sim_lab.launch.py` with a short budget, inspected live with `ros2`.

One launched graph serves every check of this module (module-scoped, in file order): the node
list equals config/sim_graph.yaml with unique names, `ros2 topic echo --once` decodes the
planner's and the driver's topics, `ros2 topic hz` reports the configured mocap rate,
`ros2 service call /qd/query` answers; then the launch ends by itself in `demo`'s order (planner,
every other node with the motors confirmed at 0, the lab last), exits 0 with no ERROR and no
traceback in its whole output, and `ros2 run tensegrity_qd report` finds every trial's bag.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from harness import free_port, share
from ros2tools.cli import Launched, Ros2, error_lines, graph_yaml_names, group_alive, node_names

pytestmark = [pytest.mark.integration, pytest.mark.slow]

N_SHARED, N_ARM = 3, 16  # 35 trials of 3.5 s at real time: about 2 min to inspect the graph live
# (19 trials, 74 s, were too few in a CI rehearsal: the experiment ended before `topic echo`)
TRIALS = N_SHARED + 2 * N_ARM
EXPERIMENT = "launch"
MOCAP_DIVISOR = 30  # the accelerated default: 300 / 30 = 10 Hz of sim time
START_TIMEOUT = 180.0  # s: every node up and the first trial done, on a loaded machine


@dataclass
class SimLaunch:
    """The launched graph of this module."""

    ros2: Ros2
    domain: int
    launch: Launched
    results: Path

    def tail(self, n: int = 6000) -> str:
        return self.launch.log()[-n:]


@pytest.fixture(scope="module")
def sim(ros2: Ros2, module_domain: int, module_tmp: Path) -> Iterator[SimLaunch]:
    results = module_tmp / "results"
    launch = ros2.start(module_domain, module_tmp / "launch.log", "launch", "tensegrity_bringup",
                        "sim_lab.launch.py", f"n_shared:={N_SHARED}", f"n_arm:={N_ARM}",
                        # real time: flat out on a quiet machine the 9 trials took 4 s of wall
                        # time and the experiment ended before `ros2 topic echo` saw a record
                        "rtf:=1", "duration:=3", "cooldown:=0.5", "seed:=1", f"results:={results}",
                        f"experiment_id:={EXPERIMENT}", f"qtm_port:={free_port()}",
                        f"live_view_port:={free_port()}", f"mocap_divisor:={MOCAP_DIVISOR}")  # fmt: skip
    try:
        yield SimLaunch(ros2, module_domain, launch, results)
    finally:
        if launch.alive():
            launch.interrupt(90)
        launch.close()
        ros2.stop_daemon(module_domain)


def listed(sim: SimLaunch, expected: set[str], *flags: str) -> tuple[list[str], str]:
    """`ros2 node list` until every expected name shows (discovery takes a while under load)."""
    deadline, names, err = time.monotonic() + START_TIMEOUT, [], ""
    while time.monotonic() < deadline and sim.launch.alive():
        done = sim.ros2.run(sim.domain, "node", "list", *flags, "--no-daemon", "--spin-time", "2")
        names, err = node_names(done.stdout), done.stderr
        if expected <= set(names):
            break
        time.sleep(1.0)
    return names, err


def test_node_list_is_the_graph_yaml(sim: SimLaunch) -> None:
    expected = graph_yaml_names(share("tensegrity_bringup", "config", "sim_graph.yaml"))
    names, err = listed(sim, expected)
    assert set(names) == expected, f"ros2 node list: {names}\n{sim.tail()}"
    assert len(names) == len(set(names)), f"duplicate node names: {names}"
    assert "share an exact name" not in err, err
    # the helpers of viz_publisher and live_view: hidden, named after their owner, no clash
    helpers = {"/_viz_publisher_sampler", "/_live_view_sampler"}
    every, err = listed(sim, expected | helpers, "--all")
    assert expected | helpers <= set(every), every
    assert len(every) == len(set(every)), f"duplicate node names: {every}"
    assert "share an exact name" not in err, err
    assert "Publisher already registered" not in sim.launch.log()


def echo_once(sim: SimLaunch, topic: str) -> dict:
    """`ros2 topic echo --once TOPIC`, decoded (again when discovery was too slow under load)."""

    def decoded(out: str) -> bool:
        return isinstance(yaml.safe_load(out.split("\n---", maxsplit=1)[0] or "null"), dict)

    out = sim.ros2.until(sim.domain, "topic", "echo", "--once", "--no-daemon", topic,
                         ready=decoded, timeout=START_TIMEOUT)  # fmt: skip
    return dict(yaml.safe_load(out.split("\n---", maxsplit=1)[0]))


def test_topic_echo_decodes_trial_state_and_status(sim: SimLaunch) -> None:
    trial = echo_once(sim, "/qd/trial")
    assert trial["experiment_id"] == EXPERIMENT
    assert 0 <= int(trial["trial_id"]) < TRIALS + 3  # retries get new ids
    assert len(trial["parameters"]) == 3
    status = echo_once(sim, "/qd/archive_status")
    assert status["experiment_id"] == EXPERIMENT
    assert status["arm"] in ("map_elites", "random")
    state = echo_once(sim, "/motors/state")
    assert len(state["speeds"]) == 3 and len(state["confirmed_speeds"]) == 3


def test_topic_hz_reports_the_configured_rate(sim: SimLaunch) -> None:
    # on sim time (-s): the stream is 300 Hz / divisor of sim time
    hz = sim.ros2.start(sim.domain, sim.launch.log_path.with_name("hz.log"), "topic", "hz",
                        "-s", "--window", "50", "/mocap/rigid_bodies")  # fmt: skip
    try:
        deadline, rates = time.monotonic() + 60, []
        while time.monotonic() < deadline and len(rates) < 4 and hz.alive():
            rates = [float(r) for r in re.findall(r"average rate: ([0-9.]+)", hz.log())]
            time.sleep(0.5)
    finally:
        hz.interrupt(15)
    assert len(rates) >= 4, f"ros2 topic hz printed no rate:\n{hz.log()[-2000:]}"
    rate = rates[-1]
    assert abs(rate - 300 / MOCAP_DIVISOR) < 0.15 * 300 / MOCAP_DIVISOR, (rate, rates)


def test_service_call_query_archive(sim: SimLaunch) -> None:
    out = sim.ros2.until(sim.domain, "service", "call", "/qd/query",
                         "tensegrity_msgs/srv/QueryArchive", "{query: 1, dx: 0.0, dy: 0.0, dpsi: 0.0}",
                         ready=lambda out: "found=True" in out, timeout=START_TIMEOUT)  # fmt: skip
    assert "found=True" in out, out


def test_launch_ends_in_order_without_errors(sim: SimLaunch) -> None:
    code = sim.launch.wait(timeout=600)
    log = sim.launch.log()
    assert code == 0, f"ros2 launch exited {code}:\n{log[-6000:]}"
    assert error_lines(log) == [], "\n".join(error_lines(log)) + "\n" + log[-6000:]
    planner = re.search(r"\[map_elites-\d+\]: process has finished cleanly", log)
    assert planner, "the planner did not finish cleanly"
    planner_done = planner.start()
    lab_stop = log.index("sending signal 'SIGINT' to process[sim_lab")
    assert planner_done < log.index("planner done: stopping") < lab_stop
    for name in ("motor_driver", "trial_recorder", "qtm_bridge", "behavior_descriptor",
                 "viz_publisher", "live_view"):  # fmt: skip
        finished = re.search(rf"\[{name}-\d+\]: process has finished cleanly", log)
        assert finished and finished.start() < lab_stop, f"{name} did not stop before the lab"
    assert "all struts commanded to 0 and acknowledged" in log[:lab_stop]
    assert re.search(r"\[sim_lab-\d+\]: process has finished cleanly", log)
    assert not group_alive(sim.launch.process.pid), "a process of the launch outlived it"


def test_bags_and_report_are_complete(sim: SimLaunch) -> None:
    exp = sim.results / EXPERIMENT
    records = [json.loads(line) for line in (exp / "trials.jsonl").read_text().splitlines()]
    assert len({r["slot"] for r in records}) == TRIALS
    bags = sorted(p.name for p in (exp / "bags").iterdir())
    assert bags == [f"trial_{int(r['trial_id']):05d}" for r in records]
    out = sim.ros2.ok(sim.domain, "run", "tensegrity_qd", "report", str(exp), timeout=300)
    assert (exp / "report" / "table1.md").is_file(), out


def test_replay_launch_into_a_live_descriptor(sim: SimLaunch) -> None:
    exp = sim.results / EXPERIMENT
    record = next(r for r in map(json.loads, (exp / "trials.jsonl").read_text().splitlines())
                  if r["status"] == 0)  # fmt: skip
    bag = exp / "bags" / f"trial_{int(record['trial_id']):05d}"
    replay = sim.ros2.start(sim.domain, sim.launch.log_path.with_name("replay.log"), "launch",
                            "tensegrity_bringup", "replay.launch.py", f"bags:={bag}", "hold:=true")  # fmt: skip
    try:
        assert replay.wait_for("replay done", START_TIMEOUT), replay.log()[-4000:]
        (on_s, on_ns), (off_s, off_ns) = (divmod(round(record[k] * 1e9), 10**9)
                                          for k in ("motors_on", "motors_off"))  # fmt: skip
        request = (f"{{start: {{sec: {on_s}, nanosec: {on_ns}}}, "
                   f"end: {{sec: {off_s}, nanosec: {off_ns}}}}}")  # fmt: skip
        out = sim.ros2.ok(sim.domain, "service", "call", "/behavior/compute",
                          "tensegrity_msgs/srv/ComputeBehavior", request, timeout=90)  # fmt: skip
        assert "success=True" in out, out
        dx = float(re.search(r"dx=([-0-9.e]+)", out).group(1))  # type: ignore[union-attr]
        dy = float(re.search(r"dy=([-0-9.e]+)", out).group(1))  # type: ignore[union-attr]
        assert abs(dx - record["dx"]) < 1e-3 and abs(dy - record["dy"]) < 1e-3, (out, record)
    finally:
        code = replay.interrupt(60)
    log = replay.log()
    assert code == 0 and error_lines(log) == [], log[-4000:]
