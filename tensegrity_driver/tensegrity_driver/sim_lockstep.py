"""Lockstep of the driver with a simulated lab: drives start and end at the sim time stamped.

Only against the simulated lab (`sim_lockstep: true`; real struts have nothing to hold). The lab
steps its physics ahead of the graph when it runs faster than real time, so a command written
"now" by the driver would land later in the physics than the driver's clock says: a 10 s drive
would be longer, by however far the physics ran ahead meanwhile. The driver therefore asks the lab
to hold its physics at the two instants that matter:

- before the start writes, a hold *now* (``HOLD_TOPIC`` carries the driver's current time); the
  lab stops at its current frame, publishes that time on /clock and confirms it on
  ``HELD_TOPIC``; the driver writes the start commands and stamps motors-on with it;
- for the end, a hold at motors-on + duration: the physics runs there and stops, the driver
  (woken by /clock) writes the stop and stamps motors-off with it, then releases (a hold of 0).

Three messages per drive, none per /clock tick. A lab that does not answer (no simulator, or one
without lockstep, or one too slow on a loaded host) costs ``timeout`` once per drive and the drive
goes on unheld: it is not refused (its trial and record are kept, as valid physics) but counted,
``holds_unconfirmed`` in the driver's ``stats_file``, and the demo and Table I's notes then say the
run is NOT exact. The lab drops a hold the driver does not release within its own timeout, so a
dead driver cannot freeze it.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMsg

from tensegrity_common import HELD_TOPIC, HOLD_TOPIC, LOCKSTEP_QOS


def write_stats(path: str | Path, stats: dict[str, Any]) -> None:
    """Write ``stats`` as JSON to ``path`` atomically (a reader never sees half a file)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(stats, indent=1))
    os.replace(tmp, target)


def to_ns(msg: ClockMsg) -> int:
    """Nanoseconds of a rosgraph_msgs/Clock message."""
    return int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)


class SimLockstep:
    """The driver's side of the hold protocol (thread-safe; blocking calls off the executor)."""

    def __init__(self, node: Node, timeout: float = 1.0) -> None:
        self.node = node
        self.timeout = timeout
        self._pub = node.create_publisher(ClockMsg, HOLD_TOPIC, LOCKSTEP_QOS)
        self._held_ns = -1
        self._held = threading.Condition()
        node.create_subscription(ClockMsg, HELD_TOPIC, self._on_held, LOCKSTEP_QOS)
        self.warned = False
        self.holds_confirmed = 0
        self.holds_unconfirmed = 0  # drives started unheld: the run is not exact

    def stats(self) -> dict[str, Any]:
        """The hold-now counts (``holds_unconfirmed``: drives that started unheld)."""
        return {"holds_confirmed": self.holds_confirmed,
                "holds_unconfirmed": self.holds_unconfirmed, "timeout_s": self.timeout}  # fmt: skip

    def _on_held(self, msg: ClockMsg) -> None:
        with self._held:
            self._held_ns = to_ns(msg)
            self._held.notify_all()

    def _publish(self, ns: int) -> None:
        sec, nanosec = divmod(max(0, ns), 1_000_000_000)
        msg = ClockMsg()
        msg.clock.sec, msg.clock.nanosec = int(sec), int(nanosec)
        self._pub.publish(msg)

    def hold_now(self) -> bool:
        """Stop the physics where it is; wait until the node's clock shows the held time.

        Returns False (after ``timeout`` wall seconds, counted in ``holds_unconfirmed``) when no
        lab confirmed a hold.
        """
        clock = self.node.get_clock()
        asked = clock.now().nanoseconds
        deadline = time.monotonic() + self.timeout
        with self._held:
            self._held_ns = -1
        self._publish(max(1, asked))
        with self._held:
            while self._held_ns < asked:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._held.wait(min(left, 0.05))
            held = self._held_ns
        if held < asked:
            self.holds_unconfirmed += 1
            if not self.warned:
                self.warned = True
                self.node.get_logger().warning(
                    f"sim_lockstep: no simulated lab confirmed a hold within {self.timeout:g} s "
                    "(real struts? set sim_lockstep false); drives run unheld, the run is NOT "
                    "exact (holds_unconfirmed in the driver's stats_file)"
                )
            return False
        self.holds_confirmed += 1
        while clock.now().nanoseconds < held and time.monotonic() < deadline + self.timeout:
            time.sleep(0.0005)  # its /clock message at the held time is on its way
        return True

    def hold_at(self, when: Time) -> None:
        """Let the physics run up to ``when`` and hold it there (replaces any earlier hold)."""
        self._publish(max(1, when.nanoseconds))

    def release(self) -> None:
        """No hold: the physics runs freely."""
        self._publish(0)
