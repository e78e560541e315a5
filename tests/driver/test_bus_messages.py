"""The BLE link process's messages to the node: batched sends, status only when it changed.

bus_process.py's child puts what its sender finds queued together into one ("batch", [...])
send, in order, and the node's reader handles each message as if it came alone; the child's
periodic status goes out only when the snapshot changed (counters alone at most every
COUNTERS_PERIOD_S).
"""

from __future__ import annotations

import socket
import threading
from dataclasses import replace
from multiprocessing.connection import Connection
from typing import Any

from tensegrity_driver.ble_link import LinkState, StrutStatus
from tensegrity_driver.bus_process import (
    SEND_BATCH,
    MotorBusProcess,
    _Child,
    same_but_counters,
)
from tensegrity_driver.strut_protocol import build_struts

STATUS = [StrutStatus(f"strut_{i}", LinkState.CONNECTED, f"C0:FF:EE:00:00:0{i}", 0, 1, 0, 1, 0, "")
          for i in (1, 2, 3)]  # fmt: skip


def test_counters_alone_are_not_news() -> None:
    moved = [replace(s, writes=s.writes + 5, keepalives=s.keepalives + 5) for s in STATUS]
    assert same_but_counters(STATUS, moved)
    assert moved != STATUS  # still a difference: sent, at most every COUNTERS_PERIOD_S
    for change in ({"speed": 120}, {"state": LinkState.DISCONNECTED}, {"confirmed": 0},
                   {"last_error": "link dropped"}):  # fmt: skip
        other = list(STATUS)
        other[1] = replace(other[1], **change)  # type: ignore[arg-type]
        assert not same_but_counters(STATUS, other), change
    assert not same_but_counters(STATUS, STATUS[:2])


def test_queued_messages_go_in_one_send_and_arrive_in_order() -> None:
    ours, theirs = socket.socketpair()
    node_end, child_end = Connection(ours.detach()), Connection(theirs.detach())
    child = _Child(child_end)
    n = SEND_BATCH + 10  # more than one batch holds
    for i in range(n):
        child.post(("telemetry", i % 3, f"{i},0".encode()))
    child.post(("state", STATUS))
    child.out.put(None)  # the sender's end
    assert child.telemetry_queued == n
    sends: list[Any] = []
    real_send = child_end.send
    child.conn = type("Counting", (), {"send": lambda _self, m: (sends.append(m[0]),
                                                                 real_send(m))})()  # fmt: skip
    sender = threading.Thread(target=child.sender)
    sender.start()
    sender.join(5.0)
    assert not sender.is_alive()
    assert child.telemetry_queued == 0
    assert sends == ["batch", "batch"]  # 75 messages in two sends: 64 + 11
    # the node's reader handles a batch message by message, in order
    bus = MotorBusProcess(build_struts(["strut_1", "strut_2", "strut_3"], {}, {}))
    seen: list[Any] = []
    bus._on_telemetry = lambda index, data: seen.append((index, data))
    bus._on_state = lambda: seen.append(("state", bus.status()))
    bus._conn, bus._closing = node_end, True  # the child's end closing is the end asked for
    reader = threading.Thread(target=bus._read)
    reader.start()
    child_end.close()
    reader.join(5.0)
    assert not reader.is_alive()
    assert seen == [(i % 3, f"{i},0".encode()) for i in range(n)] + [("state", STATUS)]
    assert bus.status()[0].state == LinkState.DISCONNECTED  # the child is gone
    node_end.close()
