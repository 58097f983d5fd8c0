"""What the bag tools (recorder, player) share: their parameters (tables in
ftc_core.parameters.tools, checked before they are declared, so that a bad value stops the tool with
one line naming the key, and declared read-only with the loop nodes' descriptors), header stamps
read from CDR bytes and message classes by name."""

from __future__ import annotations

import importlib
import struct
from typing import Any

from ftc_common.parameters import declare, given_value
from ftc_core.parameters.schema import Param, ParameterError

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
