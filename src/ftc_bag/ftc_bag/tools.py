"""What the bag tools (recorder, player) share: their parameters (a table of (default, type,
description), declared read-only and checked so that a bad value stops the tool with one line naming
the key), header stamps read from CDR bytes and message classes by name."""

from __future__ import annotations

import importlib
import struct
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.parameter import Parameter

from ftc_core.parameters.schema import ParameterError

STRING = ParameterType.PARAMETER_STRING
STRINGS = ParameterType.PARAMETER_STRING_ARRAY
DOUBLE = ParameterType.PARAMETER_DOUBLE
INTEGER = ParameterType.PARAMETER_INTEGER
BOOL = ParameterType.PARAMETER_BOOL

_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


class ParameterProblem(ParameterError):
    """A bad parameter; the message starts with the key."""


def declare_tool_parameters(node, table: dict[str, tuple[Any, int, str]]) -> dict[str, Any]:
    """Declare every entry of ``table`` ({name: (default, type, description)}) on ``node`` and return
    the values, type-checked. Raises ParameterProblem."""
    values: dict[str, Any] = {}
    for name, (default, ptype, description) in table.items():
        # doubles: dynamic typing so that `-p end_time:=5` (an integer) is accepted too
        descriptor = ParameterDescriptor(description=description, read_only=True,
                                         type=ptype, dynamic_typing=ptype == DOUBLE)
        # an empty list would be declared byte_array: declare string arrays by their type
        initial = Parameter.Type.STRING_ARRAY if default == [] else default
        try:
            value = node.declare_parameter(name, initial, descriptor).value
        except ParameterUninitializedException:
            value = None
        except (InvalidParameterTypeException, InvalidParameterValueException) as e:
            raise ParameterProblem(f"{name}: {e}") from None
        if value is None:        # not given (or `-p topics:=[]`, which comes through untyped)
            value = default
        values[name] = _check_type(name, value, ptype)
    return values


def _check_type(name: str, value: Any, ptype: int) -> Any:
    if ptype == DOUBLE:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterProblem(f"{name}: expected a number, got {value!r}")
        return float(value)
    if ptype == INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParameterProblem(f"{name}: expected an integer, got {value!r}")
        return value
    if ptype == BOOL:
        if not isinstance(value, bool):
            raise ParameterProblem(f"{name}: expected true or false, got {value!r}")
        return value
    if ptype == STRINGS:
        if value is None or (hasattr(value, "__len__") and len(value) == 0):
            return []      # an empty default is typed byte_array by rclpy
        if not all(isinstance(v, str) for v in value):
            raise ParameterProblem(f"{name}: expected a list of strings, got {value!r}")
        return list(value)
    if not isinstance(value, str):
        raise ParameterProblem(f"{name}: expected a string, got {value!r}")
    return value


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
