"""A fleet with per-robot archives through the graph: each robot's re-runs on it, its own query.

Two robots (each its nodes under /robot_i, its own simulated lab, fleet_lab.py), the planner with
``archive_scope: per_robot`` and a re-evaluation phase (``reeval_k: 1``), staying up when done:
every re-run ran on the robot whose elite it re-ran, and ``/robot_i/qd/query`` answers from that
robot's own archive (its bins, its elites; a bin only the other robot filled is empty there),
while ``/qd/query`` answers from every trial pooled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from harness import Graph
from integration.fleet_lab import FleetLab

from tensegrity_qd.core import GridSpec, TrialRecordData, archives_from_records

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]

SHORT = {"duration": 1.5, "cooldown": 0.3, "threshold": 60, "seed": 4}


def query(executor: Any, client: Any, bin_index: tuple[int, ...]) -> Any:
    """QUERY_BIN of the MAP-Elites arm through ``client``; the response."""
    from tensegrity_msgs.srv import QueryArchive

    request = QueryArchive.Request(query=QueryArchive.Request.QUERY_BIN, arm="map_elites",
                                   bin_index=list(bin_index))  # fmt: skip
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=10.0)
    assert future.done(), "no answer"
    return future.result()


def test_per_robot_reruns_and_each_robot_queries_its_own_archive(
    graph: Graph, rclpy_context: Any, tmp_path: Path
) -> None:
    import rclpy

    from tensegrity_msgs.srv import QueryArchive

    lab = FleetLab(graph, tmp_path, 2)
    lab.start_robots()
    planner = lab.start_planner(n_shared=4, n_arm=2, experiment_id="own", archive_scope="per_robot",
                                reeval_k=1, reeval_budget=4, exit_when_done=False, **SHORT)  # fmt: skip
    assert planner.wait_for_log("experiment own done", timeout=400), planner.log()[-3000:]
    records = [TrialRecordData.from_mapping(r) for r in lab.records("own")]
    by_id = {r.trial_id: r for r in records}
    runs = [r for r in records if r.phase == "reevaluation" and r.status == 0]
    assert len(runs) == 4, [(r.trial_id, r.status, r.status_detail) for r in records]
    assert all(by_id[r.parent_trial_id].robot == r.robot for r in runs)  # type: ignore[index]
    assert {r.robot for r in runs} == {"robot_1", "robot_2"}  # the budget shared between them
    search = [r for r in records if r.phase != "reevaluation"]
    own = {robot: archives_from_records([r for r in search if r.robot == robot], GridSpec(),
                                        "paper")["map_elites"]
           for robot in ("robot_1", "robot_2")}  # fmt: skip
    pooled = archives_from_records(search, GridSpec(), "paper")["map_elites"]
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("fleet_query_probe", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    try:
        clients = {name: node.create_client(QueryArchive, f"{name}/qd/query")
                   for name in ("/robot_1", "/robot_2", "")}  # fmt: skip
        for name, client in clients.items():
            assert client.wait_for_service(timeout_sec=30.0), f"no {name}/qd/query"
        only_other = 0
        for robot, archive in own.items():
            client = clients[f"/{robot}"]
            for e in archive.elites():  # its own elite in each of its bins
                got = query(executor, client, e.bin_index)
                assert got.found and got.elite.trial_id == e.trial_id, (robot, e, got.message)
            other = own["robot_2" if robot == "robot_1" else "robot_1"]
            for e in other.elites():
                if archive.elite(e.bin_index) is None:  # a bin only the other robot filled
                    only_other += 1
                    assert not query(executor, client, e.bin_index).found, (robot, e)
                    pooled_answer = query(executor, clients[""], e.bin_index)
                    assert pooled_answer.found and pooled_answer.elite.trial_id == (
                        pooled.elite(e.bin_index).trial_id)  # type: ignore[union-attr]
        assert only_other > 0  # the robots' archives differ: the query tells them apart
        print(f"own bins robot_1 {len(own['robot_1'])}, robot_2 {len(own['robot_2'])}, pooled "
              f"{len(pooled)}; {only_other} bins empty in one robot's own query, found pooled")
    finally:
        executor.shutdown()
        node.destroy_node()
    assert planner.alive()  # still up (exit_when_done false)
