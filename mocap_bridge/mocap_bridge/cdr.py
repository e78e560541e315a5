"""Pre-compiled CDR encoders for the bridge's two messages (ROS-free, byte-identical to rclpy).

Publishing a Python message object costs rclpy a field-by-field conversion to C on every frame
(≈ 40 µs for a 3-body `RigidBodyArray`); publishing serialised bytes costs ≈ 8 µs. The body names
and the frame id are fixed for a session, so each message's layout is fixed: one `struct.Struct`
per session packs a whole frame in one call. The layout is plain little-endian CDR (XCDR1, as
rmw_fastrtps writes it): a 4-byte encapsulation header, then every primitive aligned to its size
relative to the end of that header. Padding bytes are zeros here (rclpy leaves whatever was in
its buffer there; readers ignore them). `tests/mocap/test_cdr.py` checks the bytes against
`rclpy.serialization.serialize_message` for random frames.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

__all__ = ["PoseStampedEncoder", "RigidBodyArrayEncoder"]

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR little endian, no options


class _Layout:
    """Builds a struct format with CDR alignment (offsets relative to the payload start)."""

    def __init__(self) -> None:
        self.parts: list[str] = ["<"]
        self.size = 0
        self.padding: list[tuple[int, int]] = []  # (offset in the message, bytes)

    def align(self, n: int) -> None:
        pad = (-self.size) % n
        if pad:
            self.padding.append((len(_ENCAPSULATION) + self.size, pad))
            self.parts.append(f"{pad}x")
            self.size += pad

    def add(self, code: str, size: int, count: int = 1) -> None:
        self.align(size)
        self.parts.append(f"{count}{code}" if count > 1 else code)
        self.size += size * count

    def string(self, text: str) -> bytes:
        """A CDR string: u32 length incl. NUL, then the bytes with the NUL (one `s` field)."""
        data = text.encode() + b"\0"
        self.add("I", 4)
        self.parts.append(f"{len(data)}s")
        self.size += len(data)
        return data

    def header(self, frame_id: str) -> bytes:
        """std_msgs/Header: stamp (i32 sec, u32 nanosec) and frame_id."""
        self.add("i", 4)
        self.add("I", 4)
        return self.string(frame_id)

    def pose(self) -> None:
        """geometry_msgs/Pose: 3 + 4 float64."""
        self.add("d", 8, 7)

    def compile(self) -> struct.Struct:
        return struct.Struct("".join(self.parts))


class RigidBodyArrayEncoder:
    """`tensegrity_msgs/RigidBodyArray` CDR for a fixed frame id and body names."""

    def __init__(self, frame_id: str, names: Sequence[str]) -> None:
        layout = _Layout()
        self._frame_id = layout.header(frame_id)
        layout.add("I", 4)  # frame_number
        layout.add("Q", 8)  # qtm_timestamp_us
        layout.add("I", 4)  # bodies: sequence length
        self._names: list[bytes] = []
        for name in names:
            self._names.append(layout.string(name))
            layout.pose()
            layout.add("?", 1)  # tracked
            layout.add("f", 4)  # residual
        self._struct = layout.compile()
        self.padding = tuple(layout.padding)
        self.count = len(self._names)

    def encode(
        self,
        sec: int,
        nanosec: int,
        frame_number: int,
        qtm_timestamp_us: int,
        bodies: Sequence[tuple[Sequence[float], Sequence[float], bool, float]],
    ) -> bytes:
        """Serialised message; `bodies[i]` = (position xyz, quaternion xyzw, tracked, residual)."""
        if len(bodies) != self.count:
            raise ValueError(f"encoder built for {self.count} bodies, got {len(bodies)}")
        values: list[object] = [
            sec, nanosec, len(self._frame_id), self._frame_id, frame_number, qtm_timestamp_us,
            self.count,
        ]  # fmt: skip
        for name, (position, orientation, tracked, residual) in zip(
            self._names, bodies, strict=True
        ):
            values += (len(name), name, *position, *orientation, tracked, residual)
        return _ENCAPSULATION + self._struct.pack(*values)


class PoseStampedEncoder:
    """`geometry_msgs/PoseStamped` CDR for a fixed frame id."""

    def __init__(self, frame_id: str) -> None:
        layout = _Layout()
        self._frame_id = layout.header(frame_id)
        layout.pose()
        self._struct = layout.compile()
        self.padding = tuple(layout.padding)

    def encode(
        self, sec: int, nanosec: int, position: Sequence[float], orientation: Sequence[float]
    ) -> bytes:
        """Serialised message."""
        return _ENCAPSULATION + self._struct.pack(
            sec, nanosec, len(self._frame_id), self._frame_id, *position, *orientation
        )
