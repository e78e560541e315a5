"""Driver, bridge and live nodes refuse a bad parameter the way every other node does.

Each starts as a user would, with one bad value: it must exit with status 2 and say
``<name>: configuration error: ...`` naming the problem.
"""

from __future__ import annotations

from typing import Any

import pytest
from harness import Graph, wait_until


@pytest.mark.parametrize(
    ("package", "executable", "parameters", "expected"),
    [
        (
            "tensegrity_driver",
            "motor_driver",
            {"state_rate": 0.0},
            "motor_driver: configuration error: state_rate",
        ),
        (
            "mocap_bridge",
            "qtm_bridge",
            {"qos": "bogus"},
            "[qtm_bridge]: configuration error: qos 'bogus'",
        ),
        (
            "tensegrity_live",
            "viz_publisher",
            {"marker_rate": 0.0},
            "viz_publisher: configuration error: marker_rate",
        ),
        (
            "tensegrity_live",
            "live_view",
            {"port": 70000},
            "live_view: configuration error: port must be 0..65535",
        ),
    ],
)
def test_bad_parameter_is_a_named_configuration_error(
    graph: Graph, package: str, executable: str, parameters: dict[str, Any], expected: str
) -> None:
    node = graph.start(package, executable, parameters=parameters)
    assert wait_until(lambda: not node.alive(), timeout=60), node.log()
    assert node.process.returncode == 2, node.log()
    assert expected in node.log(), node.log()
