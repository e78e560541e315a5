"""Complete ROS 2 message definitions (``ros2msg`` encoding), ROS-free.

The format is the one rosbag2 writes into MCAP (``LocalMessageDefinitionSource``) and Foxglove
decodes: the top-level ``.msg`` text first, then every dependency, recursively and once each,
preceded by a line of 80 ``=`` and a line ``MSG: pkg/Type`` (the field type as written). The ``.msg`` files are read from ``<prefix>/share/<pkg>/msg/`` of every
prefix of ``AMENT_PREFIX_PATH`` (where ament installs them), or from any roots given.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

SEPARATOR = "=" * 80
PRIMITIVES = frozenset(
    {
        "bool",
        "byte",
        "char",
        "float32",
        "float64",
        "int8",
        "uint8",
        "int16",
        "uint16",
        "int32",
        "uint32",
        "int64",
        "uint64",
        "string",
        "wstring",
    }
)
_TYPE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*/msg/[A-Za-z][A-Za-z0-9_]*$")


class MessageDefinitionError(LookupError):
    """A message type or one of its dependencies cannot be resolved; the text names it."""


def normalise_type(name: str, package: str = "") -> str:
    """``pkg/Type``, ``pkg/msg/Type`` or ``Type`` (in ``package``) as ``pkg/msg/Type``."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        full = name
    elif len(parts) == 2:
        full = f"{parts[0]}/msg/{parts[1]}"
    elif len(parts) == 1 and package:
        full = f"{package}/msg/{name}"
    else:
        raise MessageDefinitionError(f"cannot resolve message type name {name!r}")
    if not _TYPE_NAME.match(full):
        raise MessageDefinitionError(f"{name!r} is not a message type name (pkg/msg/Type)")
    return full


def field_base_type(type_token: str) -> str:
    """The element type of a field type token: no array suffix, no string bound."""
    base = type_token.split("[", 1)[0]
    return base.split("<=", 1)[0]


def dependencies(text: str, package: str) -> list[str]:
    """Complex field types of one ``.msg`` text, sorted, named as rosbag2 names them.

    A qualified field type stays as written (``geometry_msgs/Pose``); an unqualified one gets the
    package (``tensegrity_msgs/Behavior``). Those names appear after ``MSG:`` (rosbag2's
    ``LocalMessageDefinitionSource`` does the same, and Foxglove's parser matches them exactly).
    """
    out: set[str] = set()
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2:
            raise MessageDefinitionError(f"{package}: malformed .msg line {raw.strip()!r}")
        base = field_base_type(tokens[0])
        if base in PRIMITIVES:
            continue
        name = base if "/" in base else f"{package}/{base}"
        normalise_type(name)  # validates
        out.add(name)
    return sorted(out)


def full_definition(msgtype: str, load: Callable[[str], str]) -> str:
    r"""The concatenated definition of ``msgtype`` as rosbag2 stores it in MCAP.

    Each dependency's text follows its first user depth-first, once, after ``"\n"``, a line of 80
    ``=`` and ``MSG: <name>``. ``load`` returns the ``.msg`` text of a ``pkg/msg/Type``.
    """
    root = normalise_type(msgtype)
    seen: set[str] = set()

    def visit(name: str, chain: tuple[str, ...]) -> str:
        if len(chain) > 50:
            raise MessageDefinitionError(f"{root}: definitions nested too deeply ({chain[-3:]})")
        try:
            text = load(normalise_type(name))
        except MessageDefinitionError as exc:
            via = " <- ".join(reversed(chain))
            raise MessageDefinitionError(f"{exc}" + (f" (needed by {via})" if via else "")) from exc
        result = text
        for dep in dependencies(text, normalise_type(name).split("/", 1)[0]):
            if dep in seen:
                continue
            seen.add(dep)
            result += f"\n{SEPARATOR}\nMSG: {dep}\n" + visit(dep, (*chain, name))
        return result

    return visit(root, ())


def share_roots(env: dict[str, str] | None = None) -> list[Path]:
    """``<prefix>/share`` of every prefix of ``AMENT_PREFIX_PATH``, in order."""
    value = (os.environ if env is None else env).get("AMENT_PREFIX_PATH", "")
    return [Path(p) / "share" for p in value.split(os.pathsep) if p]


def file_loader(roots: Iterable[Path]) -> Callable[[str], str]:
    """A loader reading ``<root>/<pkg>/msg/<Type>.msg`` from the first root that has it."""
    roots = [Path(r) for r in roots]

    def load(name: str) -> str:
        package, _, type_name = name.split("/")
        for root in roots:
            path = root / package / "msg" / f"{type_name}.msg"
            if path.is_file():
                return path.read_text()
        raise MessageDefinitionError(
            f"no {package}/msg/{type_name}.msg under {[str(r) for r in roots] or 'no roots'}"
        )

    return load


class DefinitionCache:
    """Memoised complete definitions; a type that failed once fails again without re-reading."""

    def __init__(self, roots: Sequence[Path] | None = None) -> None:
        self._load = file_loader(share_roots() if roots is None else roots)
        self._done: dict[str, str | MessageDefinitionError] = {}

    def get(self, msgtype: str) -> str:
        """The complete definition, or MessageDefinitionError (cached either way)."""
        cached = self._done.get(msgtype)
        if cached is None:
            try:
                cached = full_definition(msgtype, self._load)
            except MessageDefinitionError as exc:
                cached = exc
            self._done[msgtype] = cached
        if isinstance(cached, MessageDefinitionError):
            raise cached
        return cached
