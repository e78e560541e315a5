"""The rigid-body stream of a bag as descriptor frames, ROS-free."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from tensegrity_qd.core.descriptor import DEFAULT_BODIES, Frames
from tensegrity_qd.io.bag_io import RIGID_BODIES_TOPIC, BagError, TrialBag
from tensegrity_qd.io.rigid_bodies import STAMP_TOLERANCE, FrameStore

# --------------------------------------------------------------------------------------------
# Behavior from a bag
# --------------------------------------------------------------------------------------------


def frames_from_bag(
    bag: TrialBag, body_names: Sequence[str] = DEFAULT_BODIES, topic: str = RIGID_BODIES_TOPIC
) -> tuple[Frames, int]:
    """The bag's rigid-body stream as the live descriptor stores it; also the out-of-order drops.

    The bag's raw CDR in receive (log) order through the descriptor's own :class:`FrameStore`
    and its decoder (no deserialisation).
    """
    if bag.topics.get(topic, 0) == 0:
        raise BagError(bag.path, f"no messages on {topic} (topics: {sorted(bag.topics)})")
    store = FrameStore(body_names)
    for _, _, _, raw in bag.raw_messages([topic]):
        try:
            store.add(raw)
        except ValueError as exc:
            raise BagError(bag.path, f"{topic}: {exc}") from exc
    return store.window(), store.dropped_out_of_order


def window_frames(frames: Frames, start: float, end: float) -> Frames:
    """Frames with ``start <= stamp <= end`` (the descriptor buffer's window, same tolerance)."""
    lo = int(np.searchsorted(frames.stamps, start - STAMP_TOLERANCE, side="left"))
    hi = int(np.searchsorted(frames.stamps, end + STAMP_TOLERANCE, side="right"))
    return Frames(
        frames.stamps[lo:hi], frames.positions[lo:hi], frames.rotations[lo:hi],
        frames.tracked[lo:hi],
    )  # fmt: skip


