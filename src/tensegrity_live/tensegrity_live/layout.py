"""The shipped Foxglove / Lichtblick layout (``layouts/tensegrity_qd.json``), built in code.

The JSON is the classic layout format both Foxglove and Lichtblick import ("Import layout"):
``configById`` (panel id → panel config), ``layout`` (the react-mosaic split tree),
``globalVariables``, ``userNodes``, ``playbackConfig``. Panels:

* ``3D``: the struts (``/viz/markers`` cylinders and ``/viz/struts`` poses), the centroid trail
  of the current trial and the start frame axes, in the mocap frame;
* ``Image``: ``/viz/archive_image``, the Fig. 5-style heatmaps of each arm;
* ``Plot`` x 3: dX / dY / dPsi of every trial, coverage and QD score per arm;
* ``RawMessages``: the latest ``/qd/trial``;
* a second tab, *Navigation*: a top-down ``3D`` view of ``/viz/navigation`` (the navigator's
  target, tolerance circle, plan, the step as recorded / GP-corrected / measured, the path so far)
  over the struts, the measured displacement of each step and the latest step record.

``live_layout [FILE]`` prints (or writes) it; a unit test checks the shipped file is this output.
``live_layout --robots robot_1,robot_2 [FILE]``: the layout of a fleet, every robot in the one
3-D scene (its ``/robot_i/viz/markers``, ``/robot_i/viz/struts`` and its REP 105 body frame
``robot_i/base_link`` from ``/robot_i/viz/base_link``, labelled), in both tabs.
``--archive-scope per_robot`` (the planner's, every robot its own archive): one ``Image`` panel
per robot (``/robot_i/viz/archive_image``) where the one archive's image is.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

MARKERS_TOPIC = "/viz/markers"
STRUTS_TOPIC = "/viz/struts"
ARCHIVE_IMAGE_TOPIC = "/viz/archive_image"
TRIAL_TOPIC = "/qd/trial"
STATUS_TOPIC = "/qd/archive_status"
ARMS = ("map_elites", "random")
FIXED_FRAME = "mocap"

THREE_D = "3D!tensegrity"
IMAGE = "Image!archive"
PLOT_BEHAVIOR = "Plot!behavior"
PLOT_COVERAGE = "Plot!coverage"
PLOT_QD = "Plot!qdscore"
RAW = "RawMessages!trial"
NAVIGATION_TOPIC = "/viz/navigation"
BASE_LINK_TOPIC = "/viz/base_link"
TABS = "Tab!main"
NAV_3D = "3D!navigation"
NAV_PLOT = "Plot!navsteps"
NAV_RAW = "RawMessages!navstep"


def _series(path: str, label: str) -> dict[str, Any]:
    return {"value": path, "enabled": True, "timestampMethod": "receiveTime", "label": label}


def _plot(title: str, paths: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "title": title,
        "paths": paths,
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "showPlotValuesInLegend": True,
        "isSynced": True,
        "xAxisVal": "timestamp",
        "sidebarDimension": 240,
    }


def robot_topics(robots: Sequence[str]) -> dict[str, dict[str, Any]]:
    """The 3-D panel's topics: one robot with no namespace (``robots`` empty) or every robot."""
    if not robots:
        return {
            MARKERS_TOPIC: {"visible": True},
            STRUTS_TOPIC: {"visible": True, "type": "axis", "axisScale": 0.15},
        }
    out: dict[str, dict[str, Any]] = {}
    for robot in robots:
        ns = "/" + robot.strip("/")
        out[ns + MARKERS_TOPIC] = {"visible": True}
        out[ns + STRUTS_TOPIC] = {"visible": True, "type": "axis", "axisScale": 0.15}
        out[ns + BASE_LINK_TOPIC] = {"visible": True}
    return out


def check_robots(robots: Sequence[str]) -> list[str]:
    """Robot namespaces without slashes, each once (ValueError naming a bad or repeated one)."""
    out: list[str] = []
    for robot in robots:
        name = robot.strip().strip("/")
        if not name or not all(part.isidentifier() for part in name.split("/")):
            raise ValueError(f"robot namespace {robot!r} is not a ROS namespace like robot_1")
        if name in out:
            raise ValueError(f"robot namespace {name!r} is listed twice")
        out.append(name)
    return out


def image_panels(robots: Sequence[str], archive_scope: str) -> dict[str, str]:
    """Image panel id -> archive image topic: one per archive (per robot with ``per_robot``)."""
    if archive_scope == "shared":
        return {IMAGE: ARCHIVE_IMAGE_TOPIC}
    if archive_scope != "per_robot":
        raise ValueError(f"archive_scope must be shared or per_robot, got {archive_scope!r}")
    if not robots:
        raise ValueError("archive_scope per_robot needs the fleet's robots (--robots)")
    return {f"{IMAGE}_{r}": f"/{r}{ARCHIVE_IMAGE_TOPIC}" for r in robots}


def _row(panels: Sequence[str]) -> Any:
    """A mosaic row of equal panels (a single panel: itself)."""
    if len(panels) == 1:
        return panels[0]
    return {"direction": "row", "splitPercentage": 100.0 / len(panels), "first": panels[0],
            "second": _row(panels[1:])}  # fmt: skip


def build_layout(robots: Sequence[str] = (), archive_scope: str = "shared") -> dict[str, Any]:
    """The layout as a JSON-ready dict; ``robots``: the namespaces of a fleet (none: one robot).

    ``archive_scope``: the planner's (``per_robot``: one archive image panel per robot).
    """
    robots = check_robots(robots)
    images = image_panels(robots, archive_scope)
    three_d = {
        "cameraState": {
            "distance": 2.2,
            "perspective": True,
            "phi": 55.0,
            "thetaOffset": 35.0,
            "target": [0.0, 0.0, 0.0],
            "targetOffset": [0.0, 0.0, 0.0],
            "targetOrientation": [0.0, 0.0, 0.0, 1.0],
            "fovy": 45.0,
            "near": 0.01,
            "far": 1000.0,
        },
        "followMode": "follow-none",
        "followTf": FIXED_FRAME,
        "scene": {"transforms": {"showLabel": bool(robots)}, "backgroundColor": "#15171c"},
        "transforms": {},
        "topics": robot_topics(robots),
        "layers": {
            "grid": {
                "visible": True,
                "frameLocked": True,
                "label": "Grid (0.1 m)",
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "frameId": FIXED_FRAME,
                "size": 2,
                "divisions": 20,
                "lineWidth": 1,
                "color": "#248eff",
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
            }
        },
        "publish": {
            "type": "point",
            "poseTopic": "/move_base_simple/goal",
            "pointTopic": "/clicked_point",
            "poseEstimateTopic": "/initialpose",
            "poseEstimateXDeviation": 0.5,
            "poseEstimateYDeviation": 0.5,
            "poseEstimateThetaDeviation": 0.26179939,
        },
        "imageMode": {},
    }
    behavior = _plot(
        "Behavior of each trial (m, m, rad)",
        [
            _series(f"{TRIAL_TOPIC}.behavior.dx", "dX (m)"),
            _series(f"{TRIAL_TOPIC}.behavior.dy", "dY (m)"),
            _series(f"{TRIAL_TOPIC}.behavior.dpsi", "dPsi (rad)"),
        ],
    )
    coverage = _plot(
        "Coverage per arm",
        [_series(f'{STATUS_TOPIC}{{arm=="{arm}"}}.coverage', arm) for arm in ARMS],
    )
    qd = _plot(
        "QD score per arm",
        [_series(f'{STATUS_TOPIC}{{arm=="{arm}"}}.qd_score', arm) for arm in ARMS],
    )
    raw = {
        "topicPath": TRIAL_TOPIC,
        "diffEnabled": False,
        "diffMethod": "custom",
        "diffTopicPath": "",
        "showFullMessageForDiff": False,
        "expansion": "all",
    }
    tree = {
        "direction": "row",
        "splitPercentage": 58,
        "first": {"direction": "column", "splitPercentage": 68, "first": THREE_D,
                  "second": _row(list(images))},
        "second": {
            "direction": "column",
            "splitPercentage": 66,
            "first": {
                "direction": "column",
                "splitPercentage": 40,
                "first": PLOT_BEHAVIOR,
                "second": {"direction": "row", "first": PLOT_COVERAGE, "second": PLOT_QD},
            },
            "second": RAW,
        },
    }
    nav_3d = json.loads(json.dumps(three_d))
    nav_3d["cameraState"].update({"distance": 2.6, "phi": 0.0, "thetaOffset": 0.0})
    nav_3d["topics"] = {NAVIGATION_TOPIC: {"visible": True}, **robot_topics(robots)}
    nav_plot = _plot(
        "Measured step (m, m, rad)",
        [
            _series(f"{TRIAL_TOPIC}.behavior.dx", "dX (m)"),
            _series(f"{TRIAL_TOPIC}.behavior.dy", "dY (m)"),
            _series(f"{TRIAL_TOPIC}.behavior.dpsi", "dPsi (rad)"),
        ],
    )
    nav_tree = {
        "direction": "row",
        "splitPercentage": 64,
        "first": NAV_3D,
        "second": {"direction": "column", "splitPercentage": 50, "first": NAV_PLOT,
                   "second": NAV_RAW},
    }  # fmt: skip
    tabs = {
        "activeTabIdx": 0,
        "tabs": [
            {"title": "Experiment", "layout": tree},
            {"title": "Navigation", "layout": nav_tree},
        ],
    }
    return {
        "configById": {
            TABS: tabs,
            THREE_D: three_d,
            **{panel: {"imageMode": {"imageTopic": topic}, "cameraTopic": topic}
               for panel, topic in images.items()},
            PLOT_BEHAVIOR: behavior,
            PLOT_COVERAGE: coverage,
            PLOT_QD: qd,
            RAW: raw,
            NAV_3D: nav_3d,
            NAV_PLOT: nav_plot,
            NAV_RAW: dict(raw),
        },
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1.0},
        "layout": TABS,
    }


def layout_json(robots: Sequence[str] = (), archive_scope: str = "shared") -> str:
    """The layout file's exact text."""
    return json.dumps(build_layout(robots, archive_scope), indent=2, sort_keys=False) + "\n"


def panel_ids(tree: Any, config: dict[str, Any] | None = None) -> list[str]:
    """Every panel id of a mosaic tree, left to right (with ``config``: inside tabs too)."""
    if isinstance(tree, str):
        if config is not None and tree.startswith("Tab!"):
            inner = [panel_ids(t["layout"], config) for t in config[tree]["tabs"]]
            return [tree, *(i for ids in inner for i in ids)]
        return [tree]
    return panel_ids(tree["first"], config) + panel_ids(tree["second"], config)


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of ``live_layout``: print the layout, or write it to FILE."""
    parser = argparse.ArgumentParser(prog="live_layout", description=__doc__.split("\n\n")[0])
    parser.add_argument("file", nargs="?", type=Path, help="write here instead of stdout")
    parser.add_argument(
        "--robots",
        default="",
        help="comma-separated robot namespaces of a fleet (robot_1,robot_2): all in one scene",
    )
    parser.add_argument(
        "--archive-scope",
        default="shared",
        choices=["shared", "per_robot"],
        help="the planner's archive_scope: per_robot gives one archive image panel per robot",
    )
    args = parser.parse_args(argv)
    try:
        text = layout_json([r for r in args.robots.split(",") if r.strip()], args.archive_scope)
    except ValueError as exc:
        parser.exit(2, f"live_layout: {exc}\n")
    if args.file is None:
        sys.stdout.write(text)
    else:
        args.file.write_text(text)
        print(f"live_layout: wrote {args.file}")


if __name__ == "__main__":
    main()
