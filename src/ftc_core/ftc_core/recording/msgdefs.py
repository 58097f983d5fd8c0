"""ROS 2 message definitions (.msg texts) in the concatenated form rosbag2 stores in MCAP schemas.

No ROS import: the .msg files are found under ``<prefix>/share/<pkg>/msg/<Type>.msg`` for each
prefix of ``AMENT_PREFIX_PATH`` and for ``sys.prefix`` (where the PyPI wheels install them).

The concatenation follows rosbag2_storage_mcap's ``message_definition_cache.cpp`` (Jazzy):

* the root text is the file as it is, byte for byte;
* its dependencies are the field types found by the same regular expression rosbag2 uses
  (constants and comments give none, primitive types are skipped, an unqualified type is taken
  from the same package), visited in sorted order, depth first, each type once per definition;
* each dependency is appended as ``"\\n" + "=" * 80 + "\\n" + "MSG: " + name + "\\n" + text``,
  where ``name`` is the type as written in the field, i.e. ``pkg/Type`` (not ``pkg/msg/Type``).

Deviations, both for cases that do not occur in common_interfaces: a bare ``Header`` whose
package has no ``Header.msg`` means ``std_msgs/Header`` (rosbag2 would look for
``<pkg>/Header`` and fall back to IDL), and ``wstring`` counts as primitive.
"""

from __future__ import annotations

import functools
import json
import os
import re
import sys
from pathlib import Path

__all__ = [
    "message_definition", "msg_file", "normalize_type", "share_dirs", "type_hash",
    "MsgDefinitionError",
]

SEPARATOR = "=" * 80

# Same patterns as rosbag2_storage_mcap (PACKAGE_TYPENAME_REGEX, MSG_FIELD_TYPE_REGEX).
_TYPENAME_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")

PRIMITIVE_TYPES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string "
    "wstring".split()
)


class MsgDefinitionError(LookupError):
    """A type name is malformed or its .msg file (or a dependency's) cannot be found."""


def normalize_type(type_name: str) -> tuple[str, str, str]:
    """``'pkg/msg/Type'`` or ``'pkg/Type'`` -> ``(pkg, 'msg', Type)``."""
    m = _TYPENAME_RE.match(type_name)
    if not m:
        raise MsgDefinitionError(f"message type name {type_name!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or "msg", m.group(3)


def share_dirs() -> list[Path]:
    """The ``share`` directories searched, in order: AMENT_PREFIX_PATH entries, then sys.prefix."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    out: list[Path] = []
    for p in prefixes:
        d = Path(p) / "share"
        if d not in out:
            out.append(d)
    return out


def msg_file(type_name: str) -> Path:
    """Path of the .msg file of ``type_name``; MsgDefinitionError naming the places searched."""
    pkg, ns, name = normalize_type(type_name)
    path = _find(pkg, ns, name, tuple(str(d) for d in share_dirs()))
    if path is None:
        where = ", ".join(str(d / pkg / ns) for d in share_dirs())
        raise MsgDefinitionError(f"no {name}.msg for {type_name!r} in {where}")
    return path


@functools.lru_cache(maxsize=None)
def _find(pkg: str, ns: str, name: str, dirs: tuple[str, ...]) -> Path | None:
    for d in dirs:
        p = Path(d) / pkg / ns / f"{name}.msg"
        if p.is_file():
            return p
    return None


@functools.lru_cache(maxsize=None)
def _text(path: Path) -> str:
    # newline='' keeps the bytes as they are (rosbag2 copies the file verbatim)
    with open(path, encoding="utf-8", newline="") as f:
        return f.read()


def _dependencies(text: str, package: str) -> list[str]:
    deps: set[str] = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        if "/" not in t:
            if t == "Header" and _find(package, "msg", "Header", _dirs_key()) is None:
                t = "std_msgs/Header"
            else:
                t = f"{package}/{t}"
        deps.add(t)
    return sorted(deps)


def _dirs_key() -> tuple[str, ...]:
    return tuple(str(d) for d in share_dirs())


@functools.lru_cache(maxsize=256)
def _definition(type_name: str, dirs: tuple[str, ...]) -> str:
    seen: set[str] = set()

    def expand(name: str, depth: int) -> str:
        if depth <= 0:
            raise MsgDefinitionError(f"dependencies of {type_name!r} nest too deeply")
        pkg = normalize_type(name)[0]
        text = _text(msg_file(name))
        out = [text]
        for dep in _dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out.append(f"\n{SEPARATOR}\nMSG: {dep}\n")
                out.append(expand(dep, depth - 1))
        return "".join(out)

    return expand(type_name, 50)


def message_definition(type_name: str) -> str:
    """The full definition text of ``type_name`` (e.g. ``sensor_msgs/msg/JointState``) as
    rosbag2 stores it in an MCAP schema of encoding ``ros2msg``. Cached per type (and search path).
    """
    pkg, ns, name = normalize_type(type_name)
    return _definition(f"{pkg}/{ns}/{name}", _dirs_key())


def type_hash(type_name: str) -> str:
    """The RIHS01 type-description hash of ``type_name`` from the ``<Type>.json`` that rosidl
    installs next to the .msg (what rosbag2 stores as ``topic_type_hash``); '' if unavailable."""
    try:
        path = msg_file(type_name).with_suffix(".json")
    except MsgDefinitionError:
        return ""
    return _hash_from_json(path, "/".join(normalize_type(type_name)))


@functools.lru_cache(maxsize=None)
def _hash_from_json(path: Path, full_name: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
            hashes = json.load(f).get("type_hashes", [])
    except (OSError, ValueError):
        return ""
    return next((h.get("hash_string", "") for h in hashes if h.get("type_name") == full_name), "")
