"""What the bag tools (recorder, player, snapshot node) share: their parameters (tables in
ftc_core.parameters.tools, checked before they are declared, so that a bad value stops the tool with
one line naming the key, and declared read-only with the loop nodes' descriptors), the run metadata
their bags carry, header stamps read from CDR bytes and message classes by name."""

from __future__ import annotations

import importlib
import socket
import struct
from pathlib import Path
from typing import Any

import yaml

from ftc_common.parameters import declare, given_value
from ftc_core.parameters.schema import Param, ParameterError

try:
    from ftc_core import __version__ as FTC_CORE_VERSION
except ImportError:  # pragma: no cover
    FTC_CORE_VERSION = "unknown"

_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


class ParameterProblem(ParameterError):
    """A bad parameter; the message starts with the key."""


def declare_tool_parameters(node, table: list[Param]) -> dict[str, Any]:
    """Check every entry of ``table`` (the `-p`/file value, else the default; an integer for a double
    is that double) and declare it on ``node``; return the values. Raises ParameterProblem."""
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    values: dict[str, Any] = {}
    for param in table:
        given = given_value(param, overrides.get(param.name))
        value = _check(param, param.default if given is None else given)
        values[param.name] = declare(node, param, value)
        if isinstance(values[param.name], list):
            values[param.name] = list(values[param.name])
    return values


def _check(param: Param, value: Any) -> Any:
    name = param.name
    if param.type == "double":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterProblem(f"{name}: expected a number, got {value!r}")
        value = float(value)
    elif param.type == "integer":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterProblem(f"{name}: expected an integer, got {value!r}")
    elif param.type == "bool":
        if not isinstance(value, bool):
            raise ParameterProblem(f"{name}: expected true or false, got {value!r}")
        return value
    elif param.type == "string_array":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ParameterProblem(f"{name}: expected a list of strings, got {value!r}")
        return list(value)
    elif not isinstance(value, str):
        raise ParameterProblem(f"{name}: expected a string, got {value!r}")
    elif param.choices and value not in param.choices:
        raise ParameterProblem(f"{name}: {value!r} is not one of {', '.join(map(repr, param.choices))}")
    else:
        return value
    _check_bounds(param, value)
    return value


def _check_bounds(param: Param, value: float) -> None:
    low, high = param.min, param.max
    if param.positive and not value > 0:
        raise ParameterProblem(f"{param.name}: {value} must be > 0")
    if low is not None and high is not None and not low <= value <= high:
        raise ParameterProblem(f"{param.name}: {value} must be in {low:g}..{high:g}")
    if low is not None and value < low:
        raise ParameterProblem(f"{param.name}: {value} must be >= {low:g}")
    if high is not None and value > high:
        raise ParameterProblem(f"{param.name}: {value} must be <= {high:g}")


def check_topic_names(values: dict[str, Any], *keys: str) -> None:
    for key in keys:
        names = values[key] if isinstance(values[key], list) else [values[key]] if values[key] else []
        bad = [t for t in names if not t.startswith("/")]
        if bad:
            raise ParameterProblem(f"{key}: {bad} are not absolute topic names")


def header_stamp_ns(data: bytes) -> int | None:
    """The stamp of a serialized message whose first field is a std_msgs/Header or a
    builtin_interfaces/Time (sec: int32, nanosec: uint32 right after the 4-byte CDR encapsulation);
    None for a message too short to hold one."""
    if len(data) < 12:
        return None
    sec, nsec = (_STAMP_LE if data[1] & 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def message_class(type_name: str):
    """'sensor_msgs/msg/JointState' -> sensor_msgs.msg.JointState."""
    pkg, ns, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


def params_file_from_argv(argv: list[str]) -> str:
    """The last ``--params-file X`` after ``--ros-args`` (how a launcher hands us the preset)."""
    found = ""
    for i, arg in enumerate(argv[:-1]):
        if arg == "--params-file":
            found = argv[i + 1]
    return found


def mode_of(text: str) -> str:
    """'lockstep' / 'realtime' from the shared section of a parameter file ('' if not said)."""
    try:
        data = yaml.safe_load(text)
        lockstep = data["/**"]["ros__parameters"]["lockstep"]
    except Exception:  # noqa: BLE001 - any file we cannot read that way simply says nothing
        return ""
    return "lockstep" if lockstep else "realtime"


def run_metadata(node, metadata_file: str, argv: list[str]) -> dict[str, str]:
    """The ``ftc_ros`` record of a bag the node writes: who wrote it, how it was started, and the
    parameter file's text (``metadata_file``, else the ``--params-file`` of argv). Raises ParameterProblem."""
    meta = {"node": node.get_fully_qualified_name(), "ftc_core_version": FTC_CORE_VERSION,
            "host": socket.gethostname(), "command": " ".join(argv),
            "time_base": "simulated time (header stamps / clock), ns"}
    pfile = metadata_file or params_file_from_argv(argv)
    if pfile:
        try:
            text = Path(pfile).read_text(encoding="utf-8")
        except OSError as e:
            raise ParameterProblem(f"metadata_file: cannot read {pfile}: {e.strerror}") from None
        meta.update(parameters=text, parameter_file=str(Path(pfile).resolve()))
        if mode_of(text):
            meta["mode"] = mode_of(text)
    return meta
