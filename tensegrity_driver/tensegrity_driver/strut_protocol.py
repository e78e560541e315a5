"""ROS-free core of the motor driver: strut configuration, command encoding, goal validation, kick.

Nothing here imports rclpy or bleak, so unit tests drive it directly.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

SERVICE_UUID = "7e5a0001-3c1b-4f6e-9a51-0d1a2b3c4d5e"
COMMAND_UUID = "7e5a0002-3c1b-4f6e-9a51-0d1a2b3c4d5e"
TELEMETRY_UUID = "7e5a0003-3c1b-4f6e-9a51-0d1a2b3c4d5e"
ENCODINGS = ("ascii", "byte")
MAX_SPEED = 255
DEFAULT_STRUT_NAMES = ("strut_1", "strut_2", "strut_3")

_UUID_RE = re.compile(r"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$")
_ADDRESS_RE = re.compile(r"^[0-9A-F]{2}(:[0-9A-F]{2}){5}$")


class ConfigError(ValueError):
    """A strut configuration value is invalid."""


@dataclass(frozen=True)
class StrutConfig:
    """How to reach and command one motor strut.

    `ble_name` or `address` identifies the peripheral (an address wins when both are set).
    `min_effective_speed`: nonzero commands below it are raised to it (0 disables).
    `kick_speed`/`kick_duration`: when a motor starts from rest, write `kick_speed` for
    `kick_duration` seconds first (0 s disables).
    `telemetry_speed_field`: index of the motor speed in the telemetry CSV (the strut's own report
    confirms the speed); -1 when the telemetry carries no speed.
    """

    name: str
    ble_name: str = ""
    address: str = ""
    service_uuid: str = SERVICE_UUID
    command_uuid: str = COMMAND_UUID
    telemetry_uuid: str = TELEMETRY_UUID
    encoding: str = "ascii"
    terminator: str = ""
    write_with_response: bool = True
    min_effective_speed: int = 0
    kick_speed: int = MAX_SPEED
    kick_duration: float = 0.0
    telemetry_speed_field: int = 0

    def validate(self) -> StrutConfig:
        """Return a normalised copy (lower-case UUIDs, upper-case address) or raise ConfigError."""
        where = f"strut {self.name!r}"
        if not self.name:
            raise ConfigError("strut name must not be empty")
        if not self.ble_name and not self.address:
            raise ConfigError(f"{where}: set ble_name or address")
        address = self.address.strip().upper()
        if address and not _ADDRESS_RE.match(address):
            raise ConfigError(f"{where}: address {self.address!r} is not XX:XX:XX:XX:XX:XX")
        uuids: dict[str, str] = {}
        for key in ("service_uuid", "command_uuid", "telemetry_uuid"):
            value = str(getattr(self, key)).strip().lower()
            if key == "telemetry_uuid" and value == "":
                uuids[key] = ""
                continue
            if not _UUID_RE.match(value):
                raise ConfigError(f"{where}: {key} {getattr(self, key)!r} is not a 128-bit UUID")
            uuids[key] = value
        if self.encoding not in ENCODINGS:
            raise ConfigError(f"{where}: encoding {self.encoding!r} is not one of {ENCODINGS}")
        for key in ("min_effective_speed", "kick_speed"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
                raise ConfigError(f"{where}: {key} must be an integer in 0..255, got {value!r}")
        tsf = self.telemetry_speed_field
        if isinstance(tsf, bool) or not isinstance(tsf, int) or not -1 <= tsf <= 31:
            raise ConfigError(f"{where}: telemetry_speed_field must be in -1..31, got {tsf!r}")
        if not (math.isfinite(self.kick_duration) and 0.0 <= self.kick_duration <= 5.0):
            raise ConfigError(f"{where}: kick_duration must be in 0..5 s, got {self.kick_duration}")
        if self.encoding == "byte" and len(self.terminator.encode()) > 4:
            raise ConfigError(f"{where}: terminator longer than 4 bytes")
        return replace(
            self,
            address=address,
            service_uuid=uuids["service_uuid"],
            command_uuid=uuids["command_uuid"],
            telemetry_uuid=uuids["telemetry_uuid"],
        )

    def matches(self, name: str | None, address: str) -> bool:
        """True if an advertisement (local name, address) is this strut."""
        if self.address:
            return address.upper() == self.address
        return name == self.ble_name


STRUT_FIELDS = tuple(f.name for f in fields(StrutConfig) if f.name != "name")


def _unescape(text: str) -> str:
    r"""YAML/CLI terminators may be written escaped ("\n", "\r\n")."""
    return text.encode().decode("unicode_escape") if "\\" in text else text


def build_struts(
    names: Sequence[str], defaults: Mapping[str, Any], overrides: Mapping[str, Mapping[str, Any]]
) -> list[StrutConfig]:
    """Per-strut configs from the strut names, shared defaults and per-strut overrides."""
    if not names:
        raise ConfigError("strut_names must name at least one strut")
    if len(set(names)) != len(names):
        raise ConfigError(f"strut_names has duplicates: {list(names)}")
    struts = []
    for i, name in enumerate(names):
        values: dict[str, Any] = {k: v for k, v in defaults.items() if k in STRUT_FIELDS}
        values.update({k: v for k, v in overrides.get(name, {}).items() if k in STRUT_FIELDS})
        unknown = set(overrides.get(name, {})) - set(STRUT_FIELDS)
        if unknown:
            raise ConfigError(f"strut {name!r}: unknown setting(s) {sorted(unknown)}")
        if not values.get("ble_name") and not values.get("address"):
            values["ble_name"] = f"TQD-Strut-{i + 1}"
        if "terminator" in values:
            values["terminator"] = _unescape(str(values["terminator"]))
        if "kick_duration" in values:
            values["kick_duration"] = float(values["kick_duration"])
        struts.append(StrutConfig(name=name, **values).validate())
    keys = [s.address or s.ble_name for s in struts]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"two struts share a BLE name/address: {keys}")
    return struts


def encode_speed(speed: int, encoding: str, terminator: str = "") -> bytes:
    """The payload that commands `speed` (0..255): ASCII decimal text or one byte, + terminator."""
    if isinstance(speed, bool) or not isinstance(speed, int) or not 0 <= speed <= MAX_SPEED:
        raise ValueError(f"speed must be an integer in 0..255, got {speed!r}")
    if encoding == "ascii":
        body = str(speed).encode("ascii")
    elif encoding == "byte":
        body = bytes([speed])
    else:
        raise ValueError(f"unknown encoding {encoding!r}")
    return body + terminator.encode()


def effective_speed(speed: int, min_effective: int) -> int:
    """Nonzero speeds below the strut's minimum effective speed are raised to it."""
    return min_effective if 0 < speed < min_effective else speed


def kick_plan(previous: int, target: int, config: StrutConfig) -> tuple[int, float]:
    """(first speed to write, seconds to hold it before writing `target`) for one strut.

    A kick applies only when the motor starts from rest (previous 0, target > 0) and the kick
    is faster than the target.
    """
    if previous == 0 and target > 0 and config.kick_duration > 0 and config.kick_speed > target:
        return config.kick_speed, config.kick_duration
    return target, 0.0


def check_speeds(speeds: Sequence[int], count: int) -> str | None:
    """Reason the speeds are invalid, or None."""
    if len(speeds) != count:
        return f"expected {count} speeds (one per strut), got {len(speeds)}"
    for i, s in enumerate(speeds):
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SPEED:
            return f"speed #{i} = {s!r} is outside 0..255"
    return None


def check_drive_goal(
    speeds: Sequence[int],
    duration: float,
    count: int,
    max_duration: float,
    driving: bool,
    all_connected: bool,
    link_summary: str = "",
) -> str | None:
    """Reason a drive goal must be rejected, or None when it may run."""
    if driving:
        return "a drive is already running; cancel it first"
    reason = check_speeds(speeds, count)
    if reason:
        return reason
    if not math.isfinite(duration) or duration <= 0.0:
        return f"duration must be positive, got {duration} s"
    if duration > max_duration:
        return f"duration {duration} s exceeds max_drive_duration {max_duration} s"
    if not all_connected:
        return "not every strut is connected" + (f" ({link_summary})" if link_summary else "")
    return None


def parse_telemetry(payload: bytes) -> tuple[str, list[float]]:
    """Decode a telemetry notification: text, and its comma-separated fields as floats (NaN if not)."""
    text = payload.decode("utf-8", errors="replace").strip().strip("\x00")
    values = []
    for part in text.split(","):
        try:
            values.append(float(part))
        except ValueError:
            values.append(math.nan)
    return text, values
