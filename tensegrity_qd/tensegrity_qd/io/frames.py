"""The rigid-body stream of a bag as descriptor frames, ROS-free."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from tensegrity_qd.core import (
    DEFAULT_BODIES,
    Frames,
    quaternion_to_matrix,
)
from tensegrity_qd.io.bag_io import (
    RIGID_BODIES_TOPIC,
    BagError,
    TrialBag,
    stamp_seconds,
)

if TYPE_CHECKING:  # the archive pulls in pyribs (slow to import): only the rebuild needs it
    pass





# --------------------------------------------------------------------------------------------
# Behavior from a bag
# --------------------------------------------------------------------------------------------


def frames_from_bag(
    bag: TrialBag, body_names: Sequence[str] = DEFAULT_BODIES, topic: str = RIGID_BODIES_TOPIC
) -> tuple[Frames, int]:
    """The bag's rigid-body stream as the descriptor buffers it; also the out-of-order drops."""
    names = tuple(body_names)
    index = {n: i for i, n in enumerate(names)}
    b = len(names)
    stamps: list[float] = []
    positions: list[np.ndarray] = []
    rotations: list[np.ndarray] = []
    tracked: list[np.ndarray] = []
    newest = -math.inf
    dropped = 0
    if bag.topics.get(topic, 0) == 0:
        raise BagError(bag.path, f"no messages on {topic} (topics: {sorted(bag.topics)})")
    for _, _, msg in bag.messages([topic]):
        t = stamp_seconds(msg.header.stamp)
        if t < newest:
            dropped += 1
            continue
        newest = t
        pos = np.full((b, 3), np.nan)
        rot = np.full((b, 3, 3), np.nan)
        trk = np.zeros(b, dtype=bool)
        for body in msg.bodies:
            i = index.get(body.name)
            if i is None or not body.tracked:
                continue
            p, q = body.pose.position, body.pose.orientation
            pos[i] = (p.x, p.y, p.z)
            rot[i] = quaternion_to_matrix(q.x, q.y, q.z, q.w)
            trk[i] = bool(np.all(np.isfinite(pos[i])))
        stamps.append(t)
        positions.append(pos)
        rotations.append(rot)
        tracked.append(trk)
    if not stamps:
        return Frames.empty(b), dropped
    return (
        Frames(np.array(stamps), np.array(positions), np.array(rotations), np.array(tracked)),
        dropped,
    )


def window_frames(frames: Frames, start: float, end: float) -> Frames:
    """Frames with ``start <= stamp <= end`` (the descriptor buffer's window)."""
    lo = int(np.searchsorted(frames.stamps, start, side="left"))
    hi = int(np.searchsorted(frames.stamps, end, side="right"))
    return Frames(
        frames.stamps[lo:hi], frames.positions[lo:hi], frames.rotations[lo:hi],
        frames.tracked[lo:hi],
    )  # fmt: skip


