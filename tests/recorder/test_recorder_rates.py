"""The recorder's per-topic rate caps (`max_rates`): parsing and its clear errors."""

from __future__ import annotations

import pytest

from tensegrity_qd.nodes.recorder import DEFAULT_MAX_RATES, bag_topic, parse_max_rates


def test_rates_become_minimum_gaps() -> None:
    gaps = parse_max_rates(["/viz/markers:2", "/viz/archive_image:0.2"],
                           {"/viz/markers", "/viz/archive_image", "/mocap/rigid_bodies"})  # fmt: skip
    assert gaps == {"/viz/markers": 500_000_000, "/viz/archive_image": 5_000_000_000}


def test_defaults_cap_only_visualisation_and_ground_truth_topics() -> None:
    topics = {bag_topic(spec.rpartition(":")[0]) for spec in DEFAULT_MAX_RATES}
    assert all(t.startswith(("/viz/", "/sim/")) for t in topics)
    gaps = parse_max_rates(DEFAULT_MAX_RATES, topics | {"/mocap/rigid_bodies", "/qd/trial"})
    assert not {"/mocap/rigid_bodies", "/qd/trial"} & set(gaps)  # what the analysis reads: all
    assert gaps["/sim/rigid_bodies"] == gaps["/sim/robot_pose"] == 500_000_000


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("/viz/markers", r"is not '\[/\]topic:hz'"),
        ("/viz/markers:0", "hz > 0"),
        ("/viz/markers:-1", "hz > 0"),
        ("/viz/markers:fast", "hz > 0"),
        ("/viz/markers:inf", "hz > 0"),
        (":2", r"is not '\[/\]topic:hz'"),
        ("/not/recorded:2", "is not in 'topics'"),
    ],
)
def test_bad_rate_is_named(spec: str, problem: str) -> None:
    with pytest.raises(ValueError, match=problem) as err:
        parse_max_rates([spec], {"/viz/markers"})
    assert spec in str(err.value)


def test_a_relative_topic_is_the_robots_named_as_in_the_bag() -> None:
    """A robot's topic (relative: it resolves in the recorder's namespace) caps its bag name."""
    assert parse_max_rates(["viz/markers:2"], {"/viz/markers"}) == {"/viz/markers": 500_000_000}
    assert bag_topic("mocap/rigid_bodies") == bag_topic("/mocap/rigid_bodies") == "/mocap/rigid_bodies"


def test_topic_spec_subscribes_as_listed_and_records_the_robots_view() -> None:
    from tensegrity_qd.nodes.recorder import parse_topic_spec

    robot = parse_topic_spec("mocap/rigid_bodies:tensegrity_msgs/msg/RigidBodyArray")
    assert (robot.topic, robot.subscribe) == ("/mocap/rigid_bodies", "mocap/rigid_bodies")
    shared = parse_topic_spec("/qd/trial:tensegrity_msgs/msg/TrialRecord")
    assert (shared.topic, shared.subscribe) == ("/qd/trial", "/qd/trial")
    with pytest.raises(ValueError, match="is not"):
        parse_topic_spec("/:tensegrity_msgs/msg/TrialRecord")
