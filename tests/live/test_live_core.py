"""ROS-free core of tensegrity_live: definitions, topic selection, rate caps, markers, heatmap."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tensegrity_live import heatmap, layout, markers
from tensegrity_live.channels import (
    RateLimiter,
    TopicFilter,
    parse_rate_limits,
    rate_for,
    robot_namespaces,
)
from tensegrity_live.msgdefs import (
    SEPARATOR,
    DefinitionCache,
    MessageDefinitionError,
    dependencies,
    full_definition,
    normalise_type,
    share_roots,
)

REPO = Path(__file__).resolve().parents[2]


def fake_loader(texts: dict[str, str]):
    def load(name: str) -> str:
        if name not in texts:
            raise MessageDefinitionError(f"no {name}")
        return texts[name]

    return load


# ------------------------------------------------------------------ message definitions


def test_dependencies_skip_primitives_and_comments_and_are_named_as_rosbag2_names_them() -> None:
    text = (
        "# comment with geometry_msgs/Pose in it\n"
        "uint8 STATUS_OK = 0   # constant\n"
        "string NAME=foo#bar\n"
        "std_msgs/Header header\n"
        "Behavior behavior        # same package\n"
        "geometry_msgs/Pose[] poses\n"
        "Behavior[<=3] more\n"
        "string<=10 bounded\n"
        "float64[9] covariance\n"
    )
    assert dependencies(text, "tensegrity_msgs") == [
        "geometry_msgs/Pose",
        "std_msgs/Header",
        "tensegrity_msgs/Behavior",
    ]


def test_normalise_type_rejects_nonsense() -> None:
    assert normalise_type("geometry_msgs/Pose") == "geometry_msgs/msg/Pose"
    assert normalise_type("Behavior", "tensegrity_msgs") == "tensegrity_msgs/msg/Behavior"
    for bad in ("a/b/c/d", "pkg/srv/Foo", "Foo", "1pkg/Foo"):
        with pytest.raises(MessageDefinitionError):
            normalise_type(bad)


def test_full_definition_is_rosbag2_concatenation_each_dependency_once() -> None:
    texts = {
        "a/msg/Top": "b/Mid m1\nb/Mid m2\nb/Leaf leaf\n",
        "b/msg/Mid": "Leaf leaf\nint32 x\n",
        "b/msg/Leaf": "float64 y\n",
    }
    out = full_definition("a/msg/Top", fake_loader(texts))
    # depth-first in sorted order, as rosbag2's LocalMessageDefinitionSource::get_full_text
    assert out == (
        "b/Mid m1\nb/Mid m2\nb/Leaf leaf\n"
        f"\n{SEPARATOR}\nMSG: b/Leaf\nfloat64 y\n"
        f"\n{SEPARATOR}\nMSG: b/Mid\nLeaf leaf\nint32 x\n"
    )
    assert len(SEPARATOR) == 80 and set(SEPARATOR) == {"="}


def test_missing_dependency_names_the_chain() -> None:
    texts = {"a/msg/Top": "b/Mid m\n", "b/msg/Mid": "c/Gone g\n"}
    with pytest.raises(MessageDefinitionError, match=r"c/msg/Gone.*needed by b/Mid <- a/msg/Top"):
        full_definition("a/msg/Top", fake_loader(texts))


def test_real_definitions_parse_with_rosbags_and_match_its_fields() -> None:
    """Every installed type we serve: our text parses (rosbags) to the same fields as the store."""
    from rosbags.typesys import get_types_from_msg

    from tensegrity_qd.io import bag_io

    roots = share_roots()
    assert roots, "AMENT_PREFIX_PATH is not set: source .tqd-env.sh"
    cache = DefinitionCache(roots)
    store = bag_io.typestore()
    for msgtype in (
        "tensegrity_msgs/msg/TrialRecord",
        "tensegrity_msgs/msg/RigidBodyArray",
        "visualization_msgs/msg/MarkerArray",
        "sensor_msgs/msg/CompressedImage",
        "geometry_msgs/msg/PoseArray",
    ):
        text = cache.get(msgtype)
        parts = text.split(f"{SEPARATOR}\n")
        names = [msgtype] + [p.split("\n", 1)[0].removeprefix("MSG: ") for p in parts[1:]]
        assert len(names) == len(set(names))
        for name, part in zip(names, parts, strict=True):
            full = normalise_type(name)
            body = part if name == msgtype else part.split("\n", 1)[1]
            parsed = get_types_from_msg(body, full)[full]
            assert [f[0] for f in parsed[1]] == [f[0] for f in store.fielddefs[full][1]], name
    with pytest.raises(MessageDefinitionError):
        cache.get("no_such_pkg/msg/Nothing")
    with pytest.raises(MessageDefinitionError):  # cached failure raises again
        cache.get("no_such_pkg/msg/Nothing")


# ------------------------------------------------------------------ topic selection, rate caps


def test_topic_filter_allow_deny() -> None:
    f = TopicFilter.from_lists([], ["/parameter_events"])
    assert f.accepts("/qd/trial") and not f.accepts("/parameter_events")
    f = TopicFilter.from_lists(["/mocap/*", "/qd/trial"], ["/mocap/strut_2/*"])
    assert f.accepts("/mocap/rigid_bodies") and f.accepts("/qd/trial")
    assert not f.accepts("/mocap/strut_2/pose") and not f.accepts("/clock")
    with pytest.raises(ValueError, match="must start with '/'"):
        TopicFilter.from_lists(["qd/trial"], [])


def test_rate_limits_parse_and_lookup() -> None:
    limits = parse_rate_limits(["/mocap/rigid_bodies:30", "/sim/*:10", " "])
    assert limits == {"/mocap/rigid_bodies": 30.0, "/sim/*": 10.0}
    assert rate_for("/mocap/rigid_bodies", limits) == 30.0
    assert rate_for("/sim/robot_pose", limits) == 10.0
    assert rate_for("/qd/trial", limits) == 0.0
    assert rate_for("/qd/trial", limits, 5.0) == 5.0
    for bad in ("/x", "/x:0", "/x:-3", "/x:fast", ":3", "x:3", "/x:nan"):
        with pytest.raises(ValueError, match="rate_limits"):
            parse_rate_limits([bad])


def test_default_rate_limits_cover_every_robot_namespace() -> None:
    from tensegrity_live.live_view_node import DEFAULT_RATE_LIMITS

    limits = parse_rate_limits(DEFAULT_RATE_LIMITS)
    for topic in (
        "/mocap/rigid_bodies",
        "/robot_1/mocap/rigid_bodies",
        "/a/robot_2/mocap/rigid_bodies",
    ):
        assert rate_for(topic, limits) == 30.0, topic
    assert rate_for("/robot_1/mocap/strut_1/pose", limits) == 30.0
    assert rate_for("/robot_1/viz/markers", limits) == 0.0
    assert rate_for("/clock", limits) == 10.0


def test_robot_namespaces_from_their_mocap_topics() -> None:
    topics = ["/mocap/rigid_bodies", "/robot_2/mocap/rigid_bodies", "/robot_1/mocap/rigid_bodies",
              "/robot_1/viz/markers", "/lab_a/robot_3/mocap/rigid_bodies", "/xmocap/rigid_bodies",
              "/robot_1/mocap/rigid_bodies"]  # fmt: skip
    assert robot_namespaces(topics) == ["lab_a/robot_3", "robot_1", "robot_2"]
    assert robot_namespaces(["/mocap/rigid_bodies", "/qd/trial"]) == []


def test_robot_frame_is_rep105_base_link_at_the_centroid_with_the_reference_yaw() -> None:
    assert markers.robot_frame_id("") == "base_link"
    assert markers.robot_frame_id("/robot_1") == "robot_1/base_link"
    yaw = 0.7
    q = markers.yaw_quaternion(yaw)
    bodies = [
        markers.BodyPose("strut_1", (1.0, 2.0, 0.1), q, True),
        markers.BodyPose("strut_2", (3.0, 2.0, 0.1), (0.0, 0.0, 0.0, 1.0), True),
    ]
    origin, rotation = markers.robot_pose(bodies, "strut_1")  # type: ignore[misc]
    assert origin == pytest.approx((2.0, 2.0, 0.1))
    assert markers.yaw_of(rotation) == pytest.approx(yaw)
    assert markers.robot_pose(bodies, "strut_9") is None  # no reference strut: no frame


def test_rate_limiter_decimates_fast_stream_and_passes_slow_one() -> None:
    fast = RateLimiter(30.0)
    passed = sum(fast.allow(i / 300.0) for i in range(3000))  # 10 s at 300 Hz
    assert 290 <= passed <= 301
    assert fast.dropped == 3000 - passed
    slow = RateLimiter(30.0)
    assert all(slow.allow(i / 10.0) for i in range(100))
    assert RateLimiter(0.0).allow(0.0) and RateLimiter(0.0).allow(0.0)
    with pytest.raises(ValueError):
        RateLimiter(math.inf)


# ------------------------------------------------------------------ markers


def rot_z(yaw: float) -> markers.Quat:
    return markers.yaw_quaternion(yaw)


def rotate(q: markers.Quat, v: tuple[float, float, float]) -> np.ndarray:
    x, y, z, w = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ np.asarray(v)


def test_strut_cylinder_axis_is_the_body_x_axis() -> None:
    body = markers.BodyPose("strut_1", (0.1, 0.2, 0.05), rot_z(0.7))
    (m,) = markers.strut_markers([body], length=0.25, radius=0.008)
    assert m.type == markers.CYLINDER and m.ns == "struts" and m.position == body.position
    assert np.allclose(rotate(m.orientation, (0, 0, 1)), rotate(body.orientation, (1, 0, 0)))
    assert m.scale == pytest.approx((0.016, 0.016, 0.25))


def test_lost_body_is_translucent_or_skipped() -> None:
    nan = math.nan
    lost_finite = markers.BodyPose("strut_2", (0, 0, 0), (0, 0, 0, 1), tracked=False)
    lost_nan = markers.BodyPose("strut_3", (nan, nan, nan), (nan, nan, nan, nan), tracked=False)
    out = markers.strut_markers([lost_finite, lost_nan])
    assert [m.id for m in out] == [0] and out[0].colour[3] < 1.0
    assert markers.centroid([lost_finite, lost_nan]) is None


def test_trail_starts_at_motors_on_with_the_reference_strut_frame() -> None:
    trail = markers.TrialTrail(yaw_reference="strut_1", min_step=0.001)

    def frame(x: float, yaw: float) -> list[markers.BodyPose]:
        return [
            markers.BodyPose("strut_1", (x + 0.1, 0.0, 0.05), rot_z(yaw)),
            markers.BodyPose("strut_2", (x - 0.1, 0.1, 0.05), rot_z(0.0)),
            markers.BodyPose("strut_3", (x, -0.1, 0.05), rot_z(0.0)),
        ]

    trail.add(frame(0.0, 0.3))
    assert trail.markers() == [], "no trial yet: nothing drawn"
    trail.start("trial 4")
    for i in range(50):
        trail.add(frame(0.01 * i, 0.3 + 0.01 * i))
    assert trail.start_origin == pytest.approx((0.0, 0.0, 0.05))
    assert trail.start_yaw == pytest.approx(0.3)
    assert len(trail.points) == 50
    drawn = {(m.ns, m.id): m for m in trail.markers()}
    assert drawn[("trail", 0)].points[-1] == pytest.approx((0.49, 0.0, 0.05))
    x_axis = drawn[("start_frame", 0)].points
    direction = np.subtract(x_axis[1], x_axis[0])
    assert math.atan2(direction[1], direction[0]) == pytest.approx(0.3)
    assert drawn[("label", 0)].text == "trial 4"
    trail.start("trial 5")
    assert trail.points == [] and trail.start_origin is None


def test_quaternion_helpers() -> None:
    q = markers.quat_multiply(rot_z(0.4), rot_z(0.5))
    assert markers.yaw_of(q) == pytest.approx(0.9)


# ------------------------------------------------------------------ heatmap


def test_archive_view_shared_feeds_every_arm_and_keeps_the_best() -> None:
    view = heatmap.ArchiveView()
    assert view.add("e", "paper", "shared", 0, 0, [1, 2, 3], 0.5)
    assert view.elites("map_elites") == 1 and view.elites("random") == 1
    assert view.add("e", "paper", "map_elites", 1, 0, [1, 2, 3], 0.9)
    assert not view.add("e", "paper", "random", 2, 0, [1, 2, 3], 0.1), "lower fitness kept out"
    assert not view.add("e", "paper", "random", 3, 1, [], math.nan), "skipped trial: no bin"
    assert view.arms["map_elites"][1, 2, 3] == pytest.approx(0.9)
    assert view.arms["random"][1, 2, 3] == pytest.approx(0.5)
    assert not view.add("e", "paper", "random", 4, 0, [12, 0, 0], 1.0), "out-of-grid index"
    view.add("other", "paper", "map_elites", 0, 0, [0, 0, 0], 1.0)
    assert view.elites("map_elites") == 1 and view.arms["map_elites"][1, 2, 3] != 0.9


def test_render_places_bins_like_fig5_and_encodes_png() -> None:
    from PIL import Image

    view = heatmap.ArchiveView(shape=(12, 12, 6))
    view.add("e", "map_elites", "map_elites", 0, 0, [11, 0, 5], 3.0)  # dX max, dY min, last yaw
    g = heatmap.Geometry(cell=4, gap=2, label_height=10, margin=3)
    img = heatmap.render(view, geometry=g, labels=False)
    assert img.shape == (2 * 3 + 10 + (10 + 48 + 2), 2 * 3 + 6 * 48 + 5 * 2, 3)
    top = 3 + 10 + 10
    left = 3 + 5 * (48 + 2)
    viridis_top = heatmap.colourise(np.array([3.0]), 3.0)[0]
    cell = img[top + 11 * 4 + 1, left + 11 * 4 + 1]  # bottom-right cell of the last panel
    assert tuple(cell) == tuple(viridis_top)
    assert tuple(img[top + 1, left + 1]) == heatmap.EMPTY_RGB
    png = heatmap.encode_png(heatmap.render(view))
    decoded = Image.open(io.BytesIO(png))
    assert decoded.format == "PNG" and decoded.mode == "RGB"


# ------------------------------------------------------------------ layout


def test_shipped_layout_is_the_generated_one_and_references_our_topics() -> None:
    shipped = REPO / "src" / "tensegrity_live" / "layouts" / "tensegrity_qd.json"
    assert shipped.read_text() == layout.layout_json(), "regenerate: live_layout <file>"
    data = json.loads(shipped.read_text())
    ids = layout.panel_ids(data["layout"], data["configById"])
    assert sorted(ids) == sorted(data["configById"])
    kinds = {i.split("!")[0] for i in ids}
    assert kinds == {"Tab", "3D", "Image", "Plot", "RawMessages"}
    tabs = data["configById"][data["layout"]]["tabs"]
    assert [t["title"] for t in tabs] == ["Experiment", "Navigation"]
    three_d = data["configById"][layout.THREE_D]
    assert set(three_d["topics"]) == {"/viz/markers", "/viz/struts"}
    nav_panels = layout.panel_ids(tabs[1]["layout"], data["configById"])
    nav_topics = {t for k in nav_panels if k.startswith("3D")
                  for t in data["configById"][k]["topics"]}  # fmt: skip
    assert "/viz/navigation" in nav_topics  # the navigator's picture (tensegrity_live.nav_markers)
    assert data["configById"][layout.IMAGE]["imageMode"]["imageTopic"] == "/viz/archive_image"
    assert data["configById"][layout.RAW]["topicPath"] == "/qd/trial"
    plotted = [
        p["value"] for k in ids if k.startswith("Plot") for p in data["configById"][k]["paths"]
    ]
    assert "/qd/trial.behavior.dx" in plotted
    assert '/qd/archive_status{arm=="random"}.qd_score' in plotted
    # every plotted field exists in the message definitions
    from tensegrity_qd.io import bag_io

    store = bag_io.typestore()
    fields = {name for name, _ in store.fielddefs["tensegrity_msgs/msg/ArchiveStatus"][1]}
    assert {"coverage", "qd_score", "arm"} <= fields
    behavior = {name for name, _ in store.fielddefs["tensegrity_msgs/msg/Behavior"][1]}
    assert {"dx", "dy", "dpsi"} <= behavior
