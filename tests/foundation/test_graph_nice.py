"""A graph node's ``nice``: validated, resolved per node (a fleet's robot nodes by their graph
name) and applied to the real child process before it runs (issue 27, flat out)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tensegrity_bringup.graph import ChildSetup, GraphError, GraphRunner, NodeSpec


def test_nice_is_read_from_the_graph_file_and_validated() -> None:
    spec = NodeSpec.from_mapping({"name": "viz", "package": "p", "executable": "e", "nice": 7})
    assert spec.nice == 7
    assert NodeSpec.from_mapping({"package": "p", "executable": "e"}).nice == 0
    for bad in (-1, 20, 2.5, "5", True):
        with pytest.raises(GraphError, match="nice must be an integer 0-19"):
            NodeSpec.from_mapping({"name": "viz", "package": "p", "executable": "e", "nice": bad})


def test_the_runner_sets_nice_per_node_and_per_robot_node_by_its_graph_name() -> None:
    lab = NodeSpec("sim_lab", "tensegrity_sim", "sim_lab")
    planner = NodeSpec("map_elites", "tensegrity_qd", "map_elites", nice=2)
    driver = NodeSpec("robot_2_motor_driver", "tensegrity_driver", "motor_driver",
                      namespace="robot_2")  # fmt: skip
    viz = NodeSpec("robot_1_viz_publisher", "tensegrity_live", "viz_publisher",
                   namespace="robot_1", nice=1)  # fmt: skip
    runner = GraphRunner([lab, planner, driver, viz], nice={"motor_driver": 5,
                                                            "robot_1_viz_publisher": 9})  # fmt: skip
    assert [runner.nice_of(n) for n in (lab, planner, driver, viz)] == [0, 2, 5, 9]
    assert GraphRunner([lab]).nice_of(planner) == 2  # none given: the graph file's
    with pytest.raises(GraphError, match="nice must be an integer 0-19"):
        GraphRunner([lab], nice={"sim_lab": 25})


@pytest.mark.parametrize("levels", [0, 3])
def test_the_child_runs_that_many_nice_levels_below_its_parent(levels: int) -> None:
    here = os.nice(0)
    if here + levels > 19:
        pytest.fail(f"this test's own nice {here} leaves no room for {levels} more levels")
    # the main thread's and a thread's started later (every thread of the node)
    code = ("import os, threading\n"
            "got = []\n"
            "t = threading.Thread(target=lambda: got.append(os.getpriority(os.PRIO_PROCESS, "
            "threading.get_native_id())))\n"
            "t.start(); t.join(); print(os.nice(0), got[0])")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], preexec_fn=ChildSetup(levels),
                         capture_output=True, text=True, check=True, timeout=30).stdout  # fmt: skip
    assert out.split() == [str(here + levels)] * 2
    # a node runs in a session of its own: with autogroup scheduling that session's group is
    # what competes with the other nodes' sessions, so it carries the nice levels too
    if os.path.exists("/proc/self/autogroup"):
        group = subprocess.run(["cat", "/proc/self/autogroup"], preexec_fn=ChildSetup(levels),
                               start_new_session=True, capture_output=True, text=True,
                               check=True, timeout=30).stdout  # fmt: skip
        assert group.split()[-2:] == ["nice", str(levels)], group


def test_demo_runs_every_node_but_the_lab_below_it_flat_out_only(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from tensegrity_bringup.demo import FLAT_OUT_LAB_PRIORITY, lab_priority, parse_args

    assert FLAT_OUT_LAB_PRIORITY > 0
    assert parse_args(["--no-live-view"]).lab_priority == FLAT_OUT_LAB_PRIORITY  # --rtf 0
    assert parse_args(["--no-live-view", "--rtf", "1"]).lab_priority == 0
    assert parse_args(["--no-live-view", "--rtf", "1", "--lab-priority", "3"]).lab_priority == 3
    assert parse_args(["--no-live-view", "--lab-priority", "0"]).lab_priority == 0
    for bad in ("-1", "20", "x"):
        with pytest.raises(SystemExit):
            parse_args(["--no-live-view", "--lab-priority", bad])
        assert "--lab-priority must be an integer 0..19" in capsys.readouterr().err
    nodes = [NodeSpec("sim_lab", "a", "b"), NodeSpec("robot_1_motor_driver", "a", "b",
                                                     namespace="robot_1"),
             NodeSpec("map_elites", "a", "b")]  # fmt: skip
    assert lab_priority(nodes, 5) == {"robot_1_motor_driver": 5, "map_elites": 5}
    assert lab_priority(nodes, 0) == {}
