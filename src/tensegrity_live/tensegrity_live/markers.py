"""What the 3-D panel draws, ROS-free: struts, the centroid trail of the trial, the start frame.

Marker descriptions here are plain data (:class:`MarkerSpec`, with the ``visualization_msgs/Marker``
type and action numbers); the node turns them into messages. Units REP 103 (metres, radians),
quaternions ``(x, y, z, w)``. A tracked strut's body frame has x along the strut (the simulated
lab and the mocap bodies agree), while a Marker CYLINDER's axis is its z axis: the cylinder is the
body pose rotated +90 degrees about body y.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

ARROW, CYLINDER, LINE_STRIP, SPHERE, TEXT_VIEW_FACING = 0, 3, 4, 2, 9
ADD, DELETEALL = 0, 3

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Rgba = tuple[float, float, float, float]

STRUT_COLOURS: tuple[Rgba, ...] = (
    (0.90, 0.25, 0.20, 1.0),
    (0.20, 0.70, 0.30, 1.0),
    (0.25, 0.45, 0.95, 1.0),
)
TRAIL_COLOUR: Rgba = (1.0, 0.8, 0.1, 1.0)
AXIS_COLOURS: tuple[Rgba, Rgba, Rgba] = (
    (1.0, 0.0, 0.0, 1.0),
    (0.0, 1.0, 0.0, 1.0),
    (0.0, 0.0, 1.0, 1.0),
)
_Y_PLUS_90: Quat = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))


@dataclass(frozen=True)
class BodyPose:
    """One tracked body of a mocap frame."""

    name: str
    position: Vec3
    orientation: Quat
    tracked: bool = True

    @property
    def valid(self) -> bool:
        """Tracked and every number finite."""
        return self.tracked and all(math.isfinite(v) for v in (*self.position, *self.orientation))


@dataclass
class MarkerSpec:
    """One visualization_msgs/Marker, as plain data."""

    ns: str
    id: int
    type: int
    position: Vec3 = (0.0, 0.0, 0.0)
    orientation: Quat = (0.0, 0.0, 0.0, 1.0)
    scale: Vec3 = (1.0, 1.0, 1.0)
    colour: Rgba = (1.0, 1.0, 1.0, 1.0)
    points: list[Vec3] = field(default_factory=list)
    text: str = ""
    action: int = ADD


def quat_multiply(a: Quat, b: Quat) -> Quat:
    """Hamilton product ``a * b`` of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def yaw_of(q: Quat) -> float:
    """ZYX yaw of a quaternion (the descriptor's ``atan2(R10, R00)``), radians."""
    x, y, z, w = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quaternion(yaw: float) -> Quat:
    """Rotation by ``yaw`` about +z."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def centroid(bodies: Sequence[BodyPose]) -> Vec3 | None:
    """Mean position of the valid bodies, None if there is none."""
    valid = [b.position for b in bodies if b.valid]
    if not valid:
        return None
    c = np.mean(np.asarray(valid, dtype=float), axis=0)
    return (float(c[0]), float(c[1]), float(c[2]))


def strut_markers(
    bodies: Sequence[BodyPose], length: float = 0.25, radius: float = 0.008
) -> list[MarkerSpec]:
    """One cylinder per body (ns ``struts``, id = body order).

    A body QTM lost in this frame is drawn translucent if its pose is finite, skipped if not.
    """
    out: list[MarkerSpec] = []
    for i, body in enumerate(bodies):
        if not all(math.isfinite(v) for v in (*body.position, *body.orientation)):
            continue
        r, g, b, _ = STRUT_COLOURS[i % len(STRUT_COLOURS)]
        alpha = 1.0 if body.tracked else 0.3
        out.append(
            MarkerSpec(
                ns="struts",
                id=i,
                type=CYLINDER,
                position=body.position,
                orientation=quat_multiply(body.orientation, _Y_PLUS_90),
                scale=(2 * radius, 2 * radius, length),
                colour=(r, g, b, alpha),
            )
        )
    return out


def frame_axes_markers(
    origin: Vec3, yaw: float, ns: str = "start_frame", length: float = 0.15
) -> list[MarkerSpec]:
    """Three arrows (x red, y green, z blue) of a frame at ``origin`` rotated ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    axes: tuple[Vec3, Vec3, Vec3] = ((c, s, 0.0), (-s, c, 0.0), (0.0, 0.0, 1.0))
    out = []
    for i, axis in enumerate(axes):
        tip = (
            origin[0] + length * axis[0],
            origin[1] + length * axis[1],
            origin[2] + length * axis[2],
        )
        out.append(
            MarkerSpec(
                ns=ns,
                id=i,
                type=ARROW,
                scale=(0.01, 0.02, 0.03),  # shaft diameter, head diameter, head length
                colour=AXIS_COLOURS[i],
                points=[origin, tip],
            )
        )
    return out


def robot_frame_id(namespace: str) -> str:
    """REP 105 body frame of a robot: ``base_link``, ``robot_1/base_link`` in a namespace."""
    ns = namespace.strip("/")
    return f"{ns}/base_link" if ns else "base_link"


def robot_pose(bodies: Sequence[BodyPose], yaw_reference: str) -> tuple[Vec3, Quat] | None:
    """The robot's body frame: origin at the struts' centroid, x along the reference strut's yaw.

    The descriptor's frame (centroid, yaw of ``yaw_reference``); None while either is unknown.
    """
    c = centroid(bodies)
    ref = next((b for b in bodies if b.name == yaw_reference and b.valid), None)
    if c is None or ref is None:
        return None
    return c, yaw_quaternion(yaw_of(ref.orientation))


class TrialTrail:
    """The robot's centroid path since the current trial started, and the start frame.

    ``start`` is called when the motors turn on (the descriptor's window opens there too);
    ``add`` appends a centroid when it moved at least ``min_step`` metres, up to ``max_points``.
    """

    def __init__(
        self, yaw_reference: str = "strut_1", min_step: float = 0.002, max_points: int = 5000
    ) -> None:
        self.yaw_reference = yaw_reference
        self.min_step = min_step
        self.max_points = max_points
        self.points: list[Vec3] = []
        self.start_origin: Vec3 | None = None
        self.start_yaw: float | None = None
        self.trial_label = ""
        self._pending_start = False

    def start(self, label: str = "") -> None:
        """A new trial: clear the trail; the next valid frame defines the start frame."""
        self.points.clear()
        self.start_origin = None
        self.start_yaw = None
        self.trial_label = label
        self._pending_start = True

    def add(self, bodies: Sequence[BodyPose]) -> None:
        """Feed one mocap frame."""
        c = centroid(bodies)
        if c is None:
            return
        if self._pending_start:
            ref = next((b for b in bodies if b.name == self.yaw_reference and b.valid), None)
            if ref is None:
                return  # the frame is defined by the reference strut: wait for it
            self.start_origin = c
            self.start_yaw = yaw_of(ref.orientation)
            self._pending_start = False
        if self.start_origin is None:
            return  # no trial yet
        if self.points:
            last = self.points[-1]
            if math.dist(last, c) < self.min_step:
                return
        if len(self.points) >= self.max_points:
            del self.points[: len(self.points) // 2 : 2]  # thin the oldest half
        self.points.append(c)

    def markers(self) -> list[MarkerSpec]:
        """The trail (LINE_STRIP, ns ``trail``) and the start frame axes, if a trial started."""
        out: list[MarkerSpec] = []
        if len(self.points) >= 2:
            out.append(
                MarkerSpec(
                    ns="trail",
                    id=0,
                    type=LINE_STRIP,
                    scale=(0.005, 0.0, 0.0),
                    colour=TRAIL_COLOUR,
                    points=list(self.points),
                )
            )
        if self.start_origin is not None and self.start_yaw is not None:
            out += frame_axes_markers(self.start_origin, self.start_yaw)
            if self.trial_label:
                o = self.start_origin
                out.append(
                    MarkerSpec(
                        ns="label",
                        id=0,
                        type=TEXT_VIEW_FACING,
                        position=(o[0], o[1], o[2] + 0.25),
                        scale=(0.0, 0.0, 0.05),
                        colour=(1.0, 1.0, 1.0, 1.0),
                        text=self.trial_label,
                    )
                )
        return out
