"""ROS-free reading of the per-trial rosbag2 (MCAP) bags written by `trial_recorder`.

Only `rosbags` and `mcap` (+ `mcap-ros2-support`) are used, so the report and the offline tools run
on a laptop without ROS. A trial bag is a rosbag2 directory::

    <bag>/metadata.yaml      rosbag2 v9 metadata; custom_data holds the trial metadata (strings)
    <bag>/<bag>.mcap         the messages (raw CDR, ros2msg schemas, offered QoS per channel)
    <bag>/trial.json         sidecar: the same metadata plus per-topic counts (written at OPEN with
                             status "recording", rewritten at CLOSE)

Metadata keys (all strings): experiment_id, trial_id, parameters (JSON list of ints), status
(TrialRecord.STATUS_* as decimal), status_name, abort_reason ("" unless aborted), opened_ns,
closed_ns (receive clock, ns), trial_record_received ("true"/"false"), recorder, plus the keys of the
OPEN request's metadata_json (ours win on a clash).
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import struct
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from tensegrity_qd.core.records import MESSAGE_STAMPS, Status, record_message_fields

MSG_PACKAGE = "tensegrity_msgs"
RIGID_BODIES_TOPIC = "/mocap/rigid_bodies"
# The recorder's OPEN answer names the first mocap frame its bag holds (RecordTrial's message).
FIRST_FRAME_PREFIX = "recording; first frame stamp_ns="


def first_frame_message(stamp_ns: int) -> str:
    """The OPEN answer's message for a bag whose first mocap frame has header stamp `stamp_ns`."""
    return f"{FIRST_FRAME_PREFIX}{int(stamp_ns)}"


def first_frame_of(message: str) -> int | None:
    """The first frame stamp (ns) an OPEN answer names, or None when it names none."""
    if not message.startswith(FIRST_FRAME_PREFIX):
        return None
    try:
        return int(message[len(FIRST_FRAME_PREFIX) :].split(maxsplit=1)[0])
    except (ValueError, IndexError):
        return None
TRIAL_TOPIC = "/qd/trial"
SIDECAR = "trial.json"
OUR_TOPIC_PREFIXES = ("/mocap/", "/qd/", "/motors/", "/sim/", "/behavior")
REQUIRED_METADATA = ("experiment_id", "trial_id")

STATUS_SLUGS: dict[int, str] = {s.value: s.slug for s in Status}  # bag metadata names
STATUS_ABORTED = Status.ABORTED

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


class BagError(Exception):
    """A bag cannot be read as a trial bag; the message names the bag and the problem."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"bag {self.path}: {problem}")


# --------------------------------------------------------------------------------------------
# Type store
# --------------------------------------------------------------------------------------------


def msg_dir_candidates() -> list[Path]:
    """Directories that may hold tensegrity_msgs' .msg files, best first.

    `$TENSEGRITY_MSGS_DIR`, then `<prefix>/share/tensegrity_msgs/msg` for every prefix of
    `$AMENT_PREFIX_PATH` (what ament_index's get_package_share_directory resolves), then the
    repository's `tensegrity_msgs/msg` found by walking up from this file (source checkout).
    """
    candidates: list[Path] = []
    if override := os.environ.get("TENSEGRITY_MSGS_DIR"):
        candidates.append(Path(override))
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            candidates.append(Path(prefix) / "share" / MSG_PACKAGE / "msg")
    for parent in Path(__file__).resolve().parents:
        candidates.append(parent / MSG_PACKAGE / "msg")
    return candidates


def find_msg_dir() -> Path:
    """The first candidate directory that holds tensegrity_msgs' .msg files."""
    for candidate in msg_dir_candidates():
        if (candidate / "RigidBodyArray.msg").is_file():
            return candidate
    raise FileNotFoundError(
        "tensegrity_msgs .msg files not found (set TENSEGRITY_MSGS_DIR, source install/setup.bash, "
        "or run from the source checkout)"
    )


def custom_types(msg_dir: Path) -> dict[str, Any]:
    """Parse every .msg file of `msg_dir` as `tensegrity_msgs/msg/<stem>` (nested types included)."""
    from rosbags.typesys import get_types_from_msg

    types: dict[str, Any] = {}
    for path in sorted(msg_dir.glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{MSG_PACKAGE}/msg/{path.stem}"))
    if not types:
        raise FileNotFoundError(f"no .msg files in {msg_dir}")
    return types


@lru_cache(maxsize=1)
def typestore() -> Any:
    """A rosbags Typestore (ROS 2 Jazzy) with every tensegrity_msgs message registered."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(custom_types(find_msg_dir()))
    return store


def _base_typestore() -> Any:
    """The shared typestore, or plain Jazzy where our message definitions are not installed."""
    from rosbags.typesys import Stores, get_typestore

    try:
        return typestore()
    except FileNotFoundError:
        return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=64)
def _schema_types(msgtype: str, text: str) -> dict[str, Any]:
    """The types a bag's embedded ros2msg schema defines ({} when it does not parse)."""
    from rosbags.typesys import get_types_from_msg

    try:
        return dict(get_types_from_msg(text, msgtype))
    except Exception:
        return {}


@lru_cache(maxsize=16)
def _store_with(own: tuple[tuple[str, str], ...]) -> Any:
    """A Jazzy typestore: the bag's definitions in ``own`` ((msgtype, schema)), then ours."""
    from rosbags.typesys import Stores, get_typestore

    base = _base_typestore()
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for msgtype, text in own:
        types.update(_schema_types(msgtype, text))
    store.register({k: v for k, v in types.items() if k not in store.fielddefs})
    store.register({k: v for k, v in base.fielddefs.items() if k not in store.fielddefs})
    return store


def _bag_typestore(connections: Iterable[Any]) -> Any:
    """The shared typestore, or one with the bag's embedded schemas where they differ from it.

    A type the shared store lacks, or one of ours the bag recorded with another definition (a
    bag recorded before a field was added: its CDR has the old layout), is decoded with the
    bag's own schema.
    """
    base = _base_typestore()
    own = []
    for conn in connections:
        text = conn.msgdef.data if conn.msgdef else ""
        if not text:
            continue
        if conn.msgtype not in base.fielddefs:
            own.append((conn.msgtype, text))
        elif conn.msgtype.startswith(f"{MSG_PACKAGE}/"):
            types = _schema_types(conn.msgtype, text)
            if any(base.fielddefs.get(k) != v for k, v in types.items() if k.startswith(MSG_PACKAGE)):
                own.append((conn.msgtype, text))
    return _store_with(tuple(sorted(set(own)))) if own else base


# --------------------------------------------------------------------------------------------
# Message conversion
# --------------------------------------------------------------------------------------------


def to_plain(value: Any) -> Any:
    """A rosbags message as plain Python: dataclass → dict, numpy array → list."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [to_plain(v) for v in value]
    fields = getattr(value, "__dataclass_fields__", None)
    if fields is not None:
        return {
            name: to_plain(getattr(value, name)) for name in fields if not name.startswith("__")
        }
    if isinstance(value, np.generic):
        return value.item()
    return value


# --------------------------------------------------------------------------------------------
# Trial bags
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RigidBodySeries:
    """The rigid-body stream of a bag as arrays (N frames, B bodies).

    `stamps` are the RigidBodyArray header stamps (mocap time on the ROS clock), `receive_times`
    the bag's log times (receive time on the recorder's ROS clock), both in seconds. Positions in
    metres, quaternions (x, y, z, w); a body absent from a frame or untracked is NaN / False.
    """

    names: tuple[str, ...]
    stamps: FloatArray
    receive_times: FloatArray
    frame_numbers: npt.NDArray[np.int64]
    positions: FloatArray  # (N, B, 3)
    quaternions: FloatArray  # (N, B, 4) x, y, z, w
    tracked: BoolArray  # (N, B)
    frame_id: str = ""

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    def body(self, name: str) -> int:
        """Index of body `name` (ValueError naming the known bodies)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(
                f"no body {name!r} in the stream (bodies: {list(self.names)})"
            ) from None


@dataclass(frozen=True)
class TrialBag:
    """One trial bag: metadata and summary read eagerly, streams on demand."""

    path: Path
    metadata: dict[str, str]
    topics: dict[str, int]
    duration_s: float
    trial_record: dict[str, Any] | None
    start_ns: int = 0
    topic_types: dict[str, str] = field(default_factory=dict)

    @property
    def experiment_id(self) -> str:
        """Experiment id from the metadata."""
        return self.metadata.get("experiment_id", "")

    @property
    def trial_id(self) -> int:
        """Trial id from the metadata."""
        return int(self.metadata["trial_id"])

    @property
    def status(self) -> int:
        """TrialRecord.STATUS_* stored in the metadata (-1 when absent)."""
        try:
            return int(self.metadata.get("status", "-1"))
        except ValueError:
            return -1

    @property
    def aborted(self) -> bool:
        """True when the recorder closed the bag as aborted."""
        return self.status == STATUS_ABORTED

    @property
    def parameters(self) -> list[int]:
        """Motor parameters p from the metadata."""
        text = self.metadata.get("parameters", "[]")
        try:
            return [int(v) for v in json.loads(text)]
        except (ValueError, TypeError):
            raise BagError(
                self.path, f"metadata 'parameters' is not a JSON list: {text!r}"
            ) from None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, Any]]:
        """Yield (topic, log time ns, decoded rosbags message) in log-time order."""
        wanted = set(topics) if topics is not None else None
        for conn, timestamp, raw, store in _iter_raw(self.path, wanted):
            try:
                msg = store.deserialize_cdr(raw, conn.msgtype)
            except Exception as exc:
                raise BagError(
                    self.path, f"cannot decode a {conn.msgtype} message on {conn.topic}: {exc}"
                ) from exc
            yield conn.topic, timestamp, msg

    def raw_messages(
        self, topics: Iterable[str] | None = None
    ) -> Iterator[tuple[str, str, int, bytes]]:
        """Yield (topic, msgtype, log time ns, raw CDR) in log-time order (for replay)."""
        wanted = set(topics) if topics is not None else None
        for conn, timestamp, raw, _ in _iter_raw(self.path, wanted):
            yield conn.topic, conn.msgtype, timestamp, bytes(raw)

    def rigid_bodies(self, topic: str = RIGID_BODIES_TOPIC) -> RigidBodySeries:
        """The RigidBodyArray stream of `topic` as arrays (BagError when the topic is absent)."""
        from tensegrity_qd.io.rigid_bodies import decode_frame

        if self.topics.get(topic, 0) == 0:
            raise BagError(self.path, f"no messages on {topic} (topics: {sorted(self.topics)})")
        frames: list[tuple[int, Any]] = list((t, m) for _, t, m in self.messages([topic]))
        names: list[str] = []
        for _, msg in frames:
            for body in msg.bodies:
                if body.name not in names:
                    names.append(body.name)
        n, b = len(frames), len(names)
        index = {name: i for i, name in enumerate(names)}
        positions = np.full((n, b, 3), np.nan)
        quats = np.full((n, b, 4), np.nan)
        tracked = np.zeros((n, b), dtype=bool)
        stamps = np.empty(n)
        receive = np.empty(n)
        numbers = np.empty(n, dtype=np.int64)
        frame_id = ""
        for i, (t, msg) in enumerate(frames):
            (stamps[i], values, tracked[i]), _ = decode_frame(msg, index, keep_untracked=True)
            pose = np.asarray(values).reshape(b, 7)
            positions[i], quats[i] = pose[:, :3], pose[:, 3:]
            receive[i] = t * 1e-9
            numbers[i] = int(msg.frame_number)
            frame_id = frame_id or msg.header.frame_id
        return RigidBodySeries(
            tuple(names), stamps, receive, numbers, positions, quats, tracked, frame_id
        )


def _open_reader(path: Path) -> Any:
    """An opened rosbags Reader, or BagError explaining why not."""
    from rosbags.rosbag2 import Reader

    if not path.exists():
        raise BagError(path, "does not exist")
    if not path.is_dir():
        raise BagError(path, "is not a rosbag2 directory (expected a folder with metadata.yaml)")
    if not (path / "metadata.yaml").is_file():
        sidecar = _read_sidecar(path)
        if sidecar is not None:
            meta = sidecar.get("metadata")
            trial = meta.get("trial_id", "?") if isinstance(meta, dict) else "?"
            if sidecar.get("state") == "recording":
                raise BagError(
                    path,
                    f"missing metadata.yaml: the recording of trial {trial} was never closed "
                    "(recorder killed?)",
                )
            raise BagError(path, f"missing metadata.yaml (trial {trial}; file removed?)")
        raise BagError(path, "missing metadata.yaml (not a rosbag2 directory, or never closed)")
    sidecar = _read_sidecar(path)
    if sidecar is not None and sidecar.get("state") == "recording" and not bag_is_closed(path):
        meta = sidecar.get("metadata")
        trial = meta.get("trial_id", "?") if isinstance(meta, dict) else "?"
        raise BagError(
            path,
            f"the recording of trial {trial} was never closed (recorder killed?); "
            "`repair_bag` (run by resume) recovers it",
        )
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        raise BagError(path, f"corrupt or truncated bag: {exc}") from exc
    return reader


def _iter_raw(path: Path, topics: set[str] | None) -> Iterator[tuple[Any, int, Any, Any]]:
    reader = _open_reader(path)
    try:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        store = _bag_typestore(conns)
        if not conns:
            return
        try:
            for conn, timestamp, raw in reader.messages(connections=conns):
                yield conn, timestamp, raw, store
        except BagError:
            raise
        except Exception as exc:
            raise BagError(path, f"corrupt or truncated bag while reading messages: {exc}") from exc
    finally:
        reader.close()


def _read_sidecar(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads((path / SIDECAR).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _read_custom_data(path: Path) -> dict[str, str]:
    from ruamel.yaml import YAML

    try:
        doc = YAML(typ="safe").load((path / "metadata.yaml").read_text())
        custom = doc["rosbag2_bagfile_information"].get("custom_data") or {}
    except Exception as exc:
        raise BagError(path, f"unreadable metadata.yaml: {exc}") from exc
    return {str(k): str(v) for k, v in custom.items()}


def read_trial_bag(path: Path | str) -> TrialBag:
    """Read one trial bag's metadata, topic counts, duration and TrialRecord.

    Raises BagError for a missing directory or metadata.yaml, a corrupt or truncated MCAP, or a
    foreign bag (no experiment_id/trial_id metadata, or none of our topics).
    """
    path = Path(path)
    reader = _open_reader(path)
    try:
        topics = {name: info.msgcount for name, info in reader.topics.items()}
        types = {name: str(info.msgtype) for name, info in reader.topics.items()}
        duration_s = reader.duration * 1e-9 if reader.message_count else 0.0
        start_ns = reader.start_time if reader.message_count else 0
        conns = [c for c in reader.connections if c.topic == TRIAL_TOPIC]
        bad_types = [c.msgtype for c in conns if c.msgtype != f"{MSG_PACKAGE}/msg/TrialRecord"]
        if bad_types:
            raise BagError(path, f"{TRIAL_TOPIC} has type {bad_types[0]}, not TrialRecord")
        records: list[Any] = []
        if conns:
            store = _bag_typestore(conns)
            try:
                for conn, _, raw in reader.messages(connections=conns):
                    records.append(store.deserialize_cdr(raw, conn.msgtype))
            except Exception as exc:
                raise BagError(
                    path, f"corrupt or truncated bag reading {TRIAL_TOPIC}: {exc}"
                ) from exc
    finally:
        reader.close()
    metadata = _read_custom_data(path)
    if not metadata:
        sidecar = _read_sidecar(path)
        if sidecar is not None and isinstance(sidecar.get("metadata"), dict):
            metadata = {str(k): str(v) for k, v in sidecar["metadata"].items()}
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise BagError(
            path,
            f"foreign bag: no trial metadata {missing} in metadata.yaml custom_data "
            f"(topics: {sorted(topics)})",
        )
    try:
        trial_id = int(metadata["trial_id"])
    except ValueError:
        raise BagError(
            path, f"metadata trial_id is not an integer: {metadata['trial_id']!r}"
        ) from None
    if topics and not any(t.startswith(OUR_TOPIC_PREFIXES) for t in topics):
        raise BagError(path, f"foreign bag: none of our topics (topics: {sorted(topics)})")
    record = None
    for msg in records:
        if int(msg.trial_id) == trial_id and msg.experiment_id == metadata["experiment_id"]:
            record = to_plain(msg)
    return TrialBag(path, metadata, topics, duration_s, record, start_ns, types)


_DIGITS = re.compile(r"(\d+)")


def _name_key(path: Path) -> tuple[int, str]:
    found = _DIGITS.findall(path.name)
    return (int(found[-1]) if found else 2**62, path.name)


def iter_experiment_bags(folder: Path | str) -> Iterator[TrialBag | BagError]:
    """Every bag under `folder/bags` (or `folder` itself if it has no bags/), sorted by trial id.

    A bag that cannot be read is yielded as its BagError, in the place its name sorts to, so a
    caller can report it and carry on.
    """
    folder = Path(folder)
    bags_dir = folder / "bags" if (folder / "bags").is_dir() else folder
    if not bags_dir.is_dir():
        raise BagError(folder, "no bags/ folder")
    items: list[tuple[tuple[int, str], TrialBag | BagError]] = []
    for entry in sorted(bags_dir.iterdir()):
        if not entry.is_dir():
            continue
        try:
            bag: TrialBag | BagError = read_trial_bag(entry)
            key = (bag.trial_id, entry.name)  # type: ignore[union-attr]
        except BagError as exc:
            bag, key = exc, _name_key(entry)
        items.append((key, bag))
    items.sort(key=lambda item: item[0])
    for _, bag in items:
        yield bag


# --------------------------------------------------------------------------------------------
# Writing (used by trial_recorder and by tests)
# --------------------------------------------------------------------------------------------


def check_bag_path(path: Path | str) -> Path:
    """Validate a new bag directory path: must not exist, parent must be (made) writable.

    Creates missing parent folders. Raises BagError naming the problem.
    """
    path = Path(path)
    if not str(path) or path.name in ("", ".", ".."):
        raise BagError(path, "bag_path is empty or not a directory name")
    if path.exists() or path.is_symlink():
        raise BagError(path, "already exists (a trial bag is never overwritten)")
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(
            path, f"cannot create parent folder {parent}: {exc.strerror or exc}"
        ) from exc
    if not parent.is_dir():
        raise BagError(path, f"parent {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise BagError(path, f"parent folder {parent} is not writable")
    return path


def is_stamped(store: Any, msgtype: str) -> bool:
    """True when the message type's first field is a std_msgs/Header (stamp at CDR offset 4)."""
    try:
        fields = store.fielddefs[msgtype][1]
        first = fields[0][1]
    except (KeyError, IndexError, TypeError):
        return False
    # rosbags field descriptor: (node type, (type name, ...)) for a nested message
    return bool(fields and fields[0][0] == "header" and "std_msgs/msg/Header" in repr(first))


def header_stamp_ns(raw: bytes | memoryview) -> int:
    """Header stamp (ns) of a CDR message whose first field is a std_msgs/Header (0 if none)."""
    if len(raw) < 12:
        return 0
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return max(0, int(sec) * 1_000_000_000 + int(nanosec))


COMPRESSIONS = ("zstd", "none")
# zstd level of the chunks (1..22). 14: the bags of level 16 (+0.2 %: 3520 vs 3514 kB over 11
# 300 Hz trial bags, level 15 -0.2 %) for 73 % of its compression CPU (2.10 vs 2.87 s), the
# recorder's largest per-frame cost at 300 Hz; 13 is +4.4 %, 9 and below +9-11 % (issue 27).
DEFAULT_COMPRESSION_LEVEL = 14
DEFAULT_CHUNK_PERIOD = 2.0  # s (wall): a chunk is closed and on disk once this old
# bytes of messages: a chunk is also closed once it holds this much (one compression stays short)
DEFAULT_CHUNK_SIZE = 256 * 1024
MAX_CHUNK_SIZE = 1 << 20  # rosbags closes a chunk at 1 MiB itself


def check_writer_options(
    compression: str,
    chunk_period: float,
    compression_level: int,
    path: Path | str = ".",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> None:
    """BagError naming the problem when a TrialBagWriter option is out of range."""
    if compression not in COMPRESSIONS:
        raise BagError(path, f"compression must be 'zstd' or 'none', got {compression!r}")
    if not chunk_period >= 0 or math.isinf(chunk_period):
        raise BagError(path, f"chunk_period must be finite seconds >= 0, got {chunk_period}")
    level = compression_level
    if isinstance(level, bool) or not isinstance(level, int) or not 1 <= level <= 22:
        raise BagError(path, f"compression_level must be a zstd level 1..22, got {level!r}")
    size = chunk_size
    if isinstance(size, bool) or not isinstance(size, int) or not 1024 <= size <= MAX_CHUNK_SIZE:
        raise BagError(path, f"chunk_size must be 1024..{MAX_CHUNK_SIZE} bytes, got {size!r}")


def zstd_compressor(level: int) -> Callable[[bytes], bytes]:
    """Compress one MCAP chunk with zstd at `level` (a standard zstd frame any reader decodes)."""
    try:
        from compression import zstd  # type: ignore[import-not-found,unused-ignore]
    except ImportError:  # Python < 3.14: the backport rosbags itself uses
        from backports import zstd  # type: ignore[no-redef,unused-ignore]

    compress = zstd.compress

    def compress_chunk(data: bytes) -> bytes:
        return bytes(compress(data, level))

    return compress_chunk


class LibyamlSafeYAML:
    """Stand-in for ruamel's ``YAML(typ="safe")`` in rosbags' bag writer: libyaml's C emitter.

    rosbags dumps every connection's offered QoS (at ``add_connection``) and, at ``close``, the
    whole metadata twice with ruamel's pure-Python emitter: 50 of the recorder's 77 CPU ms per
    flat-out trial bag (issue 27). The same documents from libyaml parse to the same data (keys
    sorted, block style, unicode as is, as ruamel's safe dumper writes them); only the layout of
    a plain scalar too long for the line differs (ruamel moves it to the next line).
    """

    def __init__(self, typ: str = "safe", **_: Any) -> None:
        if typ != "safe":
            msg = f"only the safe dumper is replaced, got typ={typ!r}"
            raise ValueError(msg)
        self.default_flow_style: bool | None = False

    def dump(self, data: Any, stream: Any) -> None:
        """Write ``data`` as one YAML document to the text ``stream``."""
        import yaml

        stream.write(yaml.dump(data, Dumper=yaml.CSafeDumper, allow_unicode=True, sort_keys=True,
                               default_flow_style=self.default_flow_style))  # fmt: skip


@lru_cache(maxsize=1)
def use_libyaml_in_rosbags_writer() -> bool:
    """Let rosbags' bag writer emit its YAML with libyaml (:class:`LibyamlSafeYAML`).

    Returns False (rosbags left as it is) when PyYAML has no libyaml or this rosbags version's
    writer does not use ruamel's ``YAML`` as a module name.
    """
    import yaml
    from rosbags.rosbag2 import writer

    if not getattr(yaml, "__with_libyaml__", False) or not hasattr(writer, "YAML"):
        return False
    if writer.YAML is not LibyamlSafeYAML:
        if getattr(writer.YAML, "__module__", "").split(".")[0] != "ruamel":
            return False
        writer.YAML = LibyamlSafeYAML  # type: ignore[misc,assignment]
    return True


_MSGDEFS: dict[tuple[int, str], tuple[Any, str, str]] = {}  # (id(store), type): (store, def, hash)


def message_definition(store: Any, msgtype: str) -> tuple[str, str]:
    """(ros2msg definition, RIHS01 hash) of ``msgtype`` in ``store``, as rosbags embeds them.

    Generated once per typestore and type (rosbags' writer generates both at every connection:
    every topic of every trial bag).
    """
    key = (id(store), msgtype)
    cached = _MSGDEFS.get(key)
    if cached is None or cached[0] is not store:
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        cached = _MSGDEFS[key] = (store, msgdef, store.hash_rihs01(msgtype))
    return cached[1], cached[2]


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    tmp.replace(path)


class TrialBagWriter:
    """One open trial bag: rosbags Writer (rosbag2 v9, MCAP) fed with raw CDR.

    Topics are added on their first message (`add_topic`, with the publishers' offered QoS);
    `write` is the hot path: one dict lookup and one rosbags write per message.

    Crash safety: a provisional `metadata.yaml` (state "recording") is written at open, and the
    pending MCAP chunk is closed and flushed to the file once it is `chunk_period` wall seconds
    old (`write`, `flush_due`) or holds `chunk_size` bytes of messages (so one compression
    holds the caller's thread briefly at any message rate), so a killed recorder loses at most
    the last `chunk_period` seconds (plus the caller's `flush_due` period when the stream goes
    quiet); `repair_bag`
    turns such an unclosed bag into a readable one. Chunks are compressed with zstd at
    `compression_level` (standard MCAP chunk compression, which rosbags, the `mcap` reader and
    `ros2 bag` all read; `compression="none"` writes plain chunks). With `group_by_topic` a
    chunk's messages are written topic by topic, each topic in arrival order (MCAP leaves the
    order inside a chunk free; rosbags, the `mcap` reader and `ros2 bag` yield log-time order
    from the chunk and message indexes), so zstd sees one regular stream at a time. The
    defaults (level 14, 2 s chunks, grouped) were measured on 300 Hz trials of the simulated
    lab: 0.38 MB per 10 s trial against 0.44 MB at level 3 with 0.5 s chunks; zstd levels
    14-16 code the float32-valued poses best (14: the bag of 16 within 0.2 %, a quarter less
    compression CPU; 13 and below 4-11 % larger), and a longer
    chunk shares one compression context and one index entry per channel over more frames.
    """

    def __init__(
        self,
        path: Path | str,
        metadata: dict[str, str],
        store: Any = None,
        compression: str = "zstd",
        chunk_period: float = DEFAULT_CHUNK_PERIOD,
        compression_level: int = DEFAULT_COMPRESSION_LEVEL,
        group_by_topic: bool = True,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
    ) -> None:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        check_writer_options(compression, chunk_period, compression_level, path, chunk_size)
        use_libyaml_in_rosbags_writer()
        self.path = check_bag_path(path)
        self.metadata: dict[str, str] = {str(k): str(v) for k, v in metadata.items()}
        self._store = store if store is not None else typestore()
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.chunk_period = float(chunk_period)
        self.chunk_size = int(chunk_size)
        self._chunk_bytes = 0  # message bytes written since the last chunk was closed
        self.compression_level = int(compression_level)
        # messages of the pending chunk per topic (group_by_topic), written when it is closed
        self._pending: dict[str, list[tuple[int, bytes]]] | None = {} if group_by_topic else None
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(self.path, f"cannot create bag: {exc}") from exc
        if compression == "zstd":
            storage: Any = self._writer.storage  # rosbags' McapWriter: zstd at its default level
            if getattr(storage, "compression", None) != "zstd" or not hasattr(storage, "compressor"):
                self._writer.abort()
                raise BagError(self.path, "this rosbags version hides its zstd chunk compressor")
            storage.compressor = zstd_compressor(self.compression_level)
        self._connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}
        self.closed = False
        self._last_flush = time.monotonic()
        self._write_sidecar("recording")
        _write_provisional_metadata(self.path, self.metadata)

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self.counts.values())

    def has_topic(self, topic: str) -> bool:
        """True once `topic` has a connection in the bag."""
        return topic in self._connections

    def add_topic(self, topic: str, msgtype: str, qos: Iterable[Any] = (), store: Any = None) -> None:
        """Add a connection for `topic` (msgtype 'pkg/msg/Type'; qos: rosbags Qos profiles).

        ``store``: the typestore whose definition the bag embeds (default: the writer's).
        """
        if topic in self._connections:
            return
        store = self._store if store is None else store
        if msgtype not in store.fielddefs:
            raise BagError(self.path, f"type {msgtype} of {topic} is unknown to the typestore")
        msgdef, rihs01 = message_definition(store, msgtype)
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=list(qos)
        )
        self.counts[topic] = 0
        if self._pending is not None:
            self._pending[topic] = []

    def write(self, topic: str, timestamp_ns: int, raw: bytes | memoryview) -> None:
        """Write one raw CDR message of an added topic with log time `timestamp_ns`."""
        if self._pending is None:
            self._writer.write(self._connections[topic], timestamp_ns, raw)
        else:
            self._pending[topic].append((timestamp_ns, bytes(raw)))
        self.counts[topic] += 1
        self._chunk_bytes += len(raw)
        if (
            self._chunk_bytes >= self.chunk_size
            or time.monotonic() - self._last_flush >= self.chunk_period
        ):
            self.flush()

    def _write_pending(self) -> None:
        """Hand the pending chunk's messages to rosbags, topic by topic."""
        for topic, messages in (self._pending or {}).items():
            connection = self._connections[topic]
            for timestamp_ns, raw in messages:
                self._writer.write(connection, timestamp_ns, raw)
            messages.clear()

    def flush_due(self) -> None:
        """`flush` once the pending chunk is `chunk_period` old (a quiet stream's periodic check)."""
        if time.monotonic() - self._last_flush >= self.chunk_period:
            self.flush()

    def flush(self) -> None:
        """Close the pending chunk (if it holds messages) and push the file to the OS."""
        self._last_flush = time.monotonic()
        self._chunk_bytes = 0
        storage = getattr(self._writer, "storage", None)
        if self.closed or storage is None:
            return
        self._write_pending()
        if storage.chunk.msgs:
            storage.close_chunk()
        storage.bio.flush()

    def close(
        self, status: int, abort_reason: str = "", extra: dict[str, str] | None = None
    ) -> int:
        """Write metadata (custom_data + trial.json) and close; return the message count."""
        if self.closed:
            return self.message_count
        self.metadata.update({str(k): str(v) for k, v in (extra or {}).items()})
        self.metadata["status"] = str(int(status))
        self.metadata["status_name"] = STATUS_SLUGS.get(int(status), f"status_{int(status)}")
        self.metadata["abort_reason"] = abort_reason
        for key, value in self.metadata.items():
            self._writer.set_custom_data(key, value)
        try:
            self._write_pending()
            self._writer.close()
        except Exception:
            self._writer.abort()
            raise
        finally:
            self.closed = True
        self._write_sidecar("closed")
        return self.message_count

    def _write_sidecar(self, state: str) -> None:
        _write_json_atomic(
            self.path / SIDECAR,
            {"state": state, "metadata": self.metadata, "topics": dict(self.counts)},
        )


def _write_provisional_metadata(path: Path, custom: dict[str, str]) -> None:
    """A rosbag2 v9 metadata.yaml for a bag still being written (replaced at close)."""
    import yaml

    name = f"{path.name}.mcap"
    zero_time = {"nanoseconds_since_epoch": 0}
    info = {
        "version": 9, "storage_identifier": "mcap", "duration": {"nanoseconds": 0},
        "starting_time": zero_time, "message_count": 0, "topics_with_message_count": [],
        "compression_format": "", "compression_mode": "", "relative_file_paths": [name],
        "files": [{"path": name, "starting_time": zero_time, "duration": {"nanoseconds": 0},
                   "message_count": 0}],
        "custom_data": {**custom, "state": "recording"}, "ros_distro": "jazzy",
    }  # fmt: skip
    tmp = path / "metadata.yaml.tmp"
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml's emitter when there is one
    tmp.write_text(yaml.dump({"rosbag2_bagfile_information": info}, Dumper=dumper,
                             sort_keys=False))  # fmt: skip
    tmp.replace(path / "metadata.yaml")


def bag_is_closed(path: Path | str) -> bool:
    """True when the bag's MCAP file ends with a footer and the closing magic (a finished bag)."""
    try:
        file = mcap_file(path)
        with file.open("rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return False
            f.seek(-8, os.SEEK_END)
            return f.read(8) == b"\x89MCAP0\r\n"
    except (OSError, BagError):
        return False


@dataclass(frozen=True)
class RepairResult:
    """What `repair_bag` recovered."""

    path: Path
    messages: int
    topics: dict[str, int]
    last_log_time_ns: int  # newest message recovered (0 when none)


def trial_record_cdr(record: Any, stamp_ns: int, store: Any) -> bytes:
    """A TrialRecordData as tensegrity_msgs/TrialRecord CDR (rosbags; no ROS), stamped ``stamp_ns``."""
    t = store.types

    def stamp(seconds: float) -> Any:
        if not math.isfinite(seconds) or seconds < 0:
            return t["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
        sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
        return t["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nanosec))

    def value(key: str, v: Any) -> Any:
        return stamp(v) if key in MESSAGE_STAMPS else v

    fields = record_message_fields(record)  # the planner's table (ros_messages.record_to_msg)
    known = t[f"{MSG_PACKAGE}/msg/TrialRecord"].__dataclass_fields__  # an older bag's: fewer
    fields = {k: v for k, v in fields.items() if k in known}
    behavior = t[f"{MSG_PACKAGE}/msg/Behavior"](
        **{k: value(k, v) for k, v in fields.pop("behavior").items()}, stream_rate_hz=0.0)
    fields["parameters"] = np.array(fields["parameters"], dtype=np.uint8)
    fields["bin_index"] = np.array(fields["bin_index"], dtype=np.int32)
    msg = t[f"{MSG_PACKAGE}/msg/TrialRecord"](
        header=t["std_msgs/msg/Header"](stamp=stamp(stamp_ns / 1e9), frame_id=""),
        behavior=behavior, **{k: value(k, v) for k, v in fields.items()})
    return bytes(store.serialize_cdr(msg, f"{MSG_PACKAGE}/msg/TrialRecord"))


@dataclass(frozen=True)
class _Def:
    data: str


@dataclass(frozen=True)
class _Conn:
    """A connection's type and embedded schema, as :func:`_bag_typestore` reads them."""

    msgtype: str
    msgdef: _Def


def repair_bag(
    path: Path | str, status: int = 4, reason: str = "recording interrupted", store: Any = None,
    record: Any = None,
) -> RepairResult:
    """Recover an unclosed bag (like `ros2 bag reindex`): every complete record is kept.

    Reads the MCAP file sequentially (schemas, channels and messages of every complete chunk;
    a truncated tail is where it stops), writes them into a new bag of the same name with the
    trial's metadata (from `trial.json`) plus `status` and `abort_reason`, and keeps the
    original file inside it as `<name>.mcap.unclosed`. A bag that is already closed is left alone.
    ``record`` (the trial's TrialRecordData, from the checkpoint): written on /qd/trial when
    the bag holds no record (the planner and the recorder killed between the record and the
    bag's CLOSE), stamped at the bag's last message, so a report from the bags alone has it.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from rosbags.rosbag2.metadata import parse_qos

    path = Path(path)
    file = mcap_file(path)
    schemas: dict[int, Any] = {}
    channels: dict[int, Any] = {}
    messages: list[tuple[int, int, bytes]] = []  # (channel id, log time, data)
    with file.open("rb") as stream:
        try:
            for item in StreamReader(stream, record_size_limit=1 << 30).records:
                if isinstance(item, Schema):
                    schemas[item.id] = item
                elif isinstance(item, Channel):
                    channels[item.id] = item
                elif isinstance(item, Message):
                    messages.append((item.channel_id, item.log_time, bytes(item.data)))
        except Exception:
            pass
    sidecar = _read_sidecar(path) or {}
    metadata = {str(k): str(v) for k, v in (sidecar.get("metadata") or {}).items()}
    work = path.parent / f".repair-{path.name}"
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    writer = TrialBagWriter(work / path.name, metadata, store=store)
    topics: dict[int, str] = {}
    stores: dict[str, Any] = {}  # topic -> the typestore of its schema (an older bag's: its own)
    for cid, channel in channels.items():
        schema = schemas.get(channel.schema_id)
        if schema is None:
            continue
        qos_text = channel.metadata.get("offered_qos_profiles", "")
        text = bytes(schema.data).decode(errors="replace")
        stores[channel.topic] = _bag_typestore(
            [_Conn(schema.name, _Def(text))]) if text else writer._store  # fmt: skip
        writer.add_topic(channel.topic, schema.name, parse_qos(qos_text) if qos_text else [],
                         stores[channel.topic])  # fmt: skip
        topics[cid] = channel.topic
    newest = 0
    for cid, log_time, data in messages:
        topic = topics.get(cid)
        if topic is not None:
            writer._writer.write(writer._connections[topic], log_time, data)
            writer.counts[topic] += 1
            newest = max(newest, log_time)
    if record is not None and not writer.counts.get(TRIAL_TOPIC):
        if TRIAL_TOPIC not in writer._connections:
            writer.add_topic(TRIAL_TOPIC, f"{MSG_PACKAGE}/msg/TrialRecord", [])
        cdr = trial_record_cdr(record, newest, stores.get(TRIAL_TOPIC, writer._store))
        writer._writer.write(writer._connections[TRIAL_TOPIC], newest, cdr)
        writer.counts[TRIAL_TOPIC] = 1
    writer.close(status, reason, {"repaired": "true"})
    repaired = work / path.name
    file.replace(repaired / f"{path.name}.mcap.unclosed")
    shutil.rmtree(path)
    repaired.replace(path)
    work.rmdir()
    return RepairResult(path, writer.message_count, dict(writer.counts), newest)


def repair_interrupted_bag(
    path: Path | str, status: int = 4, reason: str = "recording interrupted", quiet_s: float = 2.0,
    record: Any = None,
) -> RepairResult | None:
    """Repair `path` when it is a bag left unclosed by a dead recorder (None: nothing to do).

    ``record``: the trial's record, for a bag that holds none (:func:`repair_bag`).

    A bag counts as left behind when its MCAP file has no footer, `trial.json` still says
    "recording" and the file has not changed for `quiet_s` seconds (no live recorder writes it).
    """
    path = Path(path)
    if not path.is_dir() or bag_is_closed(path):
        return None
    sidecar = _read_sidecar(path) or {}
    if sidecar.get("state", "recording") != "recording":
        return None
    try:
        age = time.time() - mcap_file(path).stat().st_mtime
    except (OSError, BagError):
        return None
    if age < quiet_s:
        time.sleep(quiet_s - age)
        return repair_interrupted_bag(path, status, reason, quiet_s, record)
    return repair_bag(path, status, reason, record=record)


# --------------------------------------------------------------------------------------------
# Independent reader (mcap + mcap_ros2)
# --------------------------------------------------------------------------------------------


def mcap_file(path: Path | str) -> Path:
    """The .mcap file of a bag directory (or `path` itself if it is a file)."""
    path = Path(path)
    if path.is_file():
        return path
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(path, "no .mcap file")
    return files[0]


def iter_with_mcap(
    path: Path | str, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, int, Any]]:
    """Yield (topic, log time ns, message decoded by mcap_ros2 from the embedded schema)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    file = mcap_file(path)
    try:
        with file.open("rb") as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=list(topics) if topics is not None else None
            ):
                yield channel.topic, message.log_time, decoded
    except BagError:
        raise
    except Exception as exc:
        raise BagError(path, f"mcap reader failed: {type(exc).__name__}: {exc}") from exc


def read_with_mcap(path: Path | str) -> dict[str, int]:
    """Topic → message count, every message decoded by mcap_ros2 (independent of rosbags)."""
    counts: dict[str, int] = {}
    for topic, _, _ in iter_with_mcap(path):
        counts[topic] = counts.get(topic, 0) + 1
    return counts
