"""Shared pytest fixtures: an isolated ROS domain per test and a graph of node processes."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from harness import Graph, reserve_domain_id


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: Any) -> Iterator[None]:
    """Keep each phase's report on the item so fixtures can tell whether the test failed."""
    outcome = yield
    report = outcome.get_result()
    setattr(item, "rep_" + report.when, report)


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A ROS domain id reserved for this test alone."""
    with reserve_domain_id() as domain:
        yield domain


@pytest.fixture
def graph(request: pytest.FixtureRequest, domain_id: int, tmp_path: Path) -> Iterator[Graph]:
    """Start nodes as separate processes; all stopped by PID at teardown, logs shown on failure."""
    log_dir = tmp_path / "node_logs"
    log_dir.mkdir()
    g = Graph(domain_id, log_dir)
    try:
        yield g
    finally:
        g.stop_all()
        failed = any(
            getattr(getattr(request.node, f"rep_{when}", None), "failed", False)
            for when in ("setup", "call")
        )
        if failed:
            print(f"\n===== node logs (ROS_DOMAIN_ID={domain_id}) =====\n{g.logs()}")


@pytest.fixture
def rclpy_context(domain_id: int) -> Iterator[Any]:
    """An rclpy context in the test process on the test's domain (localhost discovery)."""
    import os

    import rclpy
    from rclpy.context import Context

    from tensegrity_bringup.graph import dds_environment

    # Like the nodes: Fast DDS confined to 127.0.0.1 (the localhost profile; LOCALHOST without).
    os.environ.update(dds_environment(os.environ))
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        yield context
    finally:
        context.try_shutdown()
