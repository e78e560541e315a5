"""`ros2 launch tensegrity_bringup navigate.launch.py` under the real ROS 2 command line.

A bad argument ends the launch with the reason before any node starts. On the launched graph
(``goals:=none``: the navigator serves /navigate) ``ros2 action send_goal --feedback /navigate``
reaches a goal; Ctrl-C then ends the launch (launch signals every node at once on SIGINT): the
navigator stops by itself within launch's 5 s, with no error and no traceback, and the episode's
bags read back. (How launch_graph.ordered_end reports the other nodes' ends on SIGINT is tested
with the experiment's launch in test_sim_lab_launch.py.) The goal-sequence mode (nav_goals, the report,
the same order at its end) is what ``make navigate`` runs (tests/nav/test_navigate_command.py).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from harness import reserve_domain_id
from ros2tools.cli import Ros2, error_lines, running

pytestmark = [pytest.mark.integration, pytest.mark.slow]
START_TIMEOUT = 180.0  # s: every node up and the navigator ready, on a loaded machine


def test_a_bad_argument_stops_the_launch_before_any_node(ros2: Ros2, tmp_path: Path) -> None:
    with reserve_domain_id() as domain:
        for args, reason in [
            (["goals:=1.5,0"], "goal 1 (1.5, 0): target (1.500, 0.000) m is outside the arena"),
            (["repertoire:=/nonexistent/exp"], "does not exist"),
            (["damage:=speed=2"], "KEY one of motor_gains, floor_friction"),
            (["lab:=moon"], "lab:=moon: expected sim or real"),
        ]:
            run = ros2.run(domain, "launch", "tensegrity_bringup", "navigate.launch.py",
                           f"results:={tmp_path / 'r'}", *args, timeout=120)  # fmt: skip
            out = run.stdout + run.stderr
            assert run.returncode != 0, out
            assert reason in out, out
            assert "process started" not in out, out  # no node was started
    assert not (tmp_path / "r").exists()


def test_ros2_action_send_goal_reaches_a_goal_on_the_launched_graph(
    ros2: Ros2, tmp_path: Path
) -> None:
    from tensegrity_nav.report import read_episodes

    with reserve_domain_id() as domain:
        launch = ros2.start(domain, tmp_path / "launch.log", "launch", "tensegrity_bringup",
                            "navigate.launch.py", "goals:=none", "live_view:=false",
                            f"results:={tmp_path}", "run_id:=l")  # fmt: skip
        with running(launch, 90):
            assert launch.wait_for("navigator ready", START_TIMEOUT), launch.log()[-3000:]
            started = time.monotonic()
            goal = ros2.run(domain, "action", "send_goal", "--feedback", "/navigate",
                            "tensegrity_msgs/action/Navigate", "{x: 0.3, y: 0.1, tolerance: 0.1}",
                            timeout=420)  # fmt: skip
            print(f"send_goal answered after {time.monotonic() - started:.0f} s")
            code = launch.interrupt(90)
        ros2.stop_daemon(domain)
    out = goal.stdout
    assert goal.returncode == 0, out + goal.stderr
    assert "Goal accepted" in out and "Feedback:" in out, out
    assert "distance_left:" in out, out
    assert "Goal finished with status: SUCCEEDED" in out and "status: 0" in out, out  # REACHED
    text = launch.log_path.read_text(errors="replace")
    print(f"ros2 launch exited {code} after Ctrl-C")
    navigator = [line for line in text.splitlines() if "navigator-" in line.split(" ")[0]
                 or "[navigator-" in line]  # its output and launch's lines about it  # fmt: skip
    assert any("process has finished cleanly" in line for line in navigator), navigator[-10:]
    assert not [line for line in navigator if "failed to terminate" in line or "died" in line]
    assert not error_lines("\n".join(navigator)), error_lines("\n".join(navigator))
    episodes, problems = read_episodes([tmp_path / "l"])
    assert not problems and len(episodes) == 1 and episodes[0].reached
