"""tensegrity_common.polling.drain_handle: what a polled subscription hands over, in order."""

from __future__ import annotations

from collections import deque
from typing import Any

from tensegrity_common.polling import drain_handle


def queue_of(*messages: bytes) -> tuple[deque[tuple[bytes, Any]], Any]:
    queue: deque[tuple[bytes, Any]] = deque((m, {"n": i}) for i, m in enumerate(messages))
    return queue, lambda: queue.popleft() if queue else None


def test_every_queued_message_in_arrival_order() -> None:
    queue, take = queue_of(b"a", b"b", b"c")
    got: list[bytes] = []
    assert drain_handle(take, got.append) == 3
    assert got == [b"a", b"b", b"c"] and not queue
    assert drain_handle(take, got.append) == 0  # an empty queue: nothing, no call
    assert got == [b"a", b"b", b"c"]


def test_a_limit_leaves_the_rest_queued() -> None:
    queue, take = queue_of(b"a", b"b", b"c", b"d", b"e")
    got: list[bytes] = []
    assert drain_handle(take, got.append, limit=2) == 2
    assert got == [b"a", b"b"] and [m for m, _ in queue] == [b"c", b"d", b"e"]
    assert drain_handle(take, got.append) == 3
    assert got == [b"a", b"b", b"c", b"d", b"e"]
