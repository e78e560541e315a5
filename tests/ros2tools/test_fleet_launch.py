"""`ros2 launch tensegrity_bringup sim_lab.launch.py robots:=2` under the real `ros2 launch`.

One sim_lab hosts two robots; each robot's nodes run under /robot_i (`ros2 node list` shows
them there, none at the root), the fleet's one shared qtm_bridge at the root (the default
`mocap_bridge:=shared`), the planner drives both, and the launch ends by itself in order
with exit 0: every trial record names its robot, both robots ran trials, every slot once.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from harness import free_port
from ros2tools.cli import Ros2, error_lines, node_names

pytestmark = [pytest.mark.integration, pytest.mark.slow]

N_SHARED, N_ARM = 4, 3
ROBOT_NODES = ("motor_driver", "behavior_descriptor", "trial_recorder")  # the bridge: shared


def test_launch_two_robots(ros2: Ros2, module_domain: int, module_tmp: Path) -> None:
    results = module_tmp / "results"
    launch = ros2.start(module_domain, module_tmp / "launch.log", "launch", "tensegrity_bringup",
                        "sim_lab.launch.py", "robots:=2", f"n_shared:={N_SHARED}",
                        f"n_arm:={N_ARM}", "rtf:=0", "duration:=2", "cooldown:=0.5", "seed:=3",
                        f"results:={results}", "experiment_id:=fleet", f"qtm_port:={free_port()}",
                        "live_view:=false")  # fmt: skip
    try:
        expected = {f"/robot_{i}/{n}" for i in (1, 2) for n in ROBOT_NODES} | {
            "/map_elites", "/sim_lab", "/qtm_bridge"}
        deadline, names = time.monotonic() + 180, []
        while time.monotonic() < deadline and launch.alive():
            done = ros2.run(module_domain, "node", "list", "--no-daemon", "--spin-time", "2")
            names = node_names(done.stdout)
            if expected <= set(names):
                break
            time.sleep(1.0)
        assert expected <= set(names), (names, launch.log()[-4000:])
        assert not {f"/{n}" for n in ROBOT_NODES} & set(names), names  # no robot at the root
        assert not {f"/robot_{i}/qtm_bridge" for i in (1, 2)} & set(names), names  # one bridge
        code = launch.wait(timeout=600)
    finally:
        if launch.alive():
            launch.interrupt(90)
        launch.close()
        ros2.stop_daemon(module_domain)
    log = launch.log()
    assert code == 0, log[-5000:]
    assert not error_lines(log), error_lines(log)
    records = [json.loads(x) for x in (results / "fleet" / "trials.jsonl").read_text().splitlines()]
    done = sorted(r["slot"] for r in records if r["status"] in (0, 1))
    assert done == list(range(N_SHARED + 2 * N_ARM))
    assert {r["robot"] for r in records if r["status"] == 0} == {"robot_1", "robot_2"}
