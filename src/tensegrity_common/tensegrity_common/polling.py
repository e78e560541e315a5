"""Subscriptions taken from in batches instead of a callback per message (high-rate streams).

A 300 Hz stream costs a subscriber one executor wake-up and one Python callback per message:
measured here (one raw ``RigidBodyArray`` topic at 300 Hz, ``EventsExecutor``) 0.05-0.07 cores,
against 0.016-0.019 cores when the same messages wait in the middleware's queue and a 20 Hz
timer takes them all (an idle node alone costs 0.013). :class:`PolledSubscription` puts the
subscription on a hidden helper node (:func:`tensegrity_common.helper_node`) that no executor
spins, so nothing wakes per message; the owner calls :meth:`PolledSubscription.drain` from a
timer of its own (and more often while something waits for the stream). The messages are the
same, in the same order; the queue (the subscription's QoS depth) must hold a poll period of them.

The helper's subscription is the owner's topic after the owner's remapping and namespace
(``resolve_topic_name``); ``ros2 node info`` lists it under the helper (``--all``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from rclpy.exceptions import InvalidHandle
from rclpy.node import Node
from rclpy.qos import QoSProfile

from tensegrity_common.node_shell import helper_node

__all__ = ["PolledSubscription", "drain_handle"]


def _ignore(_msg: Any) -> None:
    """The helper's callback: never called (nobody spins the helper node)."""


def drain_handle(take: Callable[[], tuple[bytes, Any] | None], handle: Callable[[bytes], object],
                 limit: int = 0) -> int:  # fmt: skip
    """Hand what ``take`` returns (raw CDR, info) to ``handle`` until it returns None.

    ``limit`` > 0 bounds the messages taken in one call. Returns how many were taken.
    """
    count = 0
    while limit <= 0 or count < limit:
        taken = take()
        if taken is None:
            break
        count += 1
        handle(taken[0])
    return count


class PolledSubscription:
    """A raw-CDR subscription of ``owner``'s ``topic`` that is drained, never spun.

    ``helper``: the hidden node to create it on (one for all of an owner's polled topics);
    default a new one named ``_<owner>_<role>``.
    """

    def __init__(self, owner: Node, msg_type: Any, topic: str, qos: QoSProfile,
                 role: str = "polled", helper: Node | None = None) -> None:  # fmt: skip
        self.helper = helper if helper is not None else helper_node(owner, role)
        self.msg_type = msg_type
        self.topic = owner.resolve_topic_name(topic)
        self.subscription = self.helper.create_subscription(
            msg_type, self.topic, _ignore, qos, raw=True
        )

    def drain(self, handle: Callable[[bytes], object], limit: int = 0) -> int:
        """Hand every queued message to ``handle`` in arrival order; how many were taken.

        ``limit`` > 0 takes at most that many. Nothing (0) once the subscription is destroyed.
        """
        sub = self.subscription
        try:
            with sub.handle:
                return drain_handle(lambda: sub.handle.take_message(self.msg_type, True),
                                    handle, limit)  # fmt: skip
        except InvalidHandle:  # destroyed at shutdown
            return 0

    def destroy(self) -> None:
        """Destroy the subscription (the helper node stays its creator's)."""
        with contextlib.suppress(Exception):
            self.helper.destroy_subscription(self.subscription)
