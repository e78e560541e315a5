"""The navigation picture (/viz/navigation), ROS-free."""

from __future__ import annotations

import math

from tensegrity_live.markers import ARROW, DELETEALL, LINE_STRIP
from tensegrity_live.nav_markers import NavigationView, world_end


def test_the_picture_follows_an_episode() -> None:
    view = NavigationView(arena=(0.0, 0.0, 1.0))
    view.start((0.3, 0.1), 0.1, None)
    first = view.markers()
    assert first[0].action == DELETEALL
    assert {m.ns for m in first[1:]} == {"nav_target", "nav_arena"}
    (circle,) = [m for m in first if m.ns == "nav_target" and m.type == LINE_STRIP]
    assert all(math.isclose(math.dist(p[:2], (0.3, 0.1)), 0.1) for p in circle.points)

    view.planned((0.0, 0.0, math.pi / 2), [(0.0, 0.2, 1.6), (0.2, 0.2, 1.6)], (0.1, 0.0, 0.0),
                 (0.2, 0.0, 0.0), "step 1")  # fmt: skip
    by_ns = {m.ns: m for m in view.markers()}
    assert {"nav_plan", "nav_recorded", "nav_predicted", "nav_label"} <= set(by_ns)
    assert "nav_measured" not in by_ns and "nav_path" not in by_ns
    assert len(by_ns["nav_plan"].points) == 3
    # a robot-frame step is drawn in the mocap frame: +x of a robot facing +y is +y
    pred = by_ns["nav_predicted"]
    assert pred.type == ARROW
    assert math.isclose(pred.points[1][0], 0.0, abs_tol=1e-12)
    assert math.isclose(pred.points[1][1], 0.2)

    view.stepped((0.15, 0.01, 0.0), (-0.01, 0.15, 1.6), "step 1 done")
    by_ns = {m.ns: m for m in view.markers()}
    assert [p[:2] for p in by_ns["nav_path"].points] == [(0.0, 0.0), (-0.01, 0.15)]
    assert by_ns["nav_measured"].points[1][:2] == world_end((0.0, 0.0, math.pi / 2), (0.15, 0.01))
    assert by_ns["nav_label"].text == "step 1 done"
