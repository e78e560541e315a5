"""The recorder's per-topic rate caps (`max_rates`): parsing and its clear errors."""

from __future__ import annotations

import pytest

from tensegrity_qd.nodes.recorder import DEFAULT_MAX_RATES, parse_max_rates


def test_rates_become_minimum_gaps() -> None:
    gaps = parse_max_rates(["/viz/markers:2", "/viz/archive_image:0.2"],
                           {"/viz/markers", "/viz/archive_image", "/mocap/rigid_bodies"})  # fmt: skip
    assert gaps == {"/viz/markers": 500_000_000, "/viz/archive_image": 5_000_000_000}


def test_defaults_cap_only_visualisation_and_ground_truth_topics() -> None:
    topics = {spec.rpartition(":")[0] for spec in DEFAULT_MAX_RATES}
    assert all(t.startswith(("/viz/", "/sim/")) for t in topics)
    gaps = parse_max_rates(DEFAULT_MAX_RATES, topics | {"/mocap/rigid_bodies", "/qd/trial"})
    assert not {"/mocap/rigid_bodies", "/qd/trial"} & set(gaps)  # what the analysis reads: all
    assert gaps["/sim/rigid_bodies"] == gaps["/sim/robot_pose"] == 500_000_000


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("/viz/markers", "is not '/topic:hz'"),
        ("/viz/markers:0", "hz > 0"),
        ("/viz/markers:-1", "hz > 0"),
        ("/viz/markers:fast", "hz > 0"),
        ("/viz/markers:inf", "hz > 0"),
        ("viz/markers:2", "is not '/topic:hz'"),
        ("/not/recorded:2", "is not in 'topics'"),
    ],
)
def test_bad_rate_is_named(spec: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem) as err:
        parse_max_rates([spec], {"/viz/markers"})
    assert spec in str(err.value)
