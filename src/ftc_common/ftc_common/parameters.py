"""Declaring a node's parameters from the ftc_core schema, and validating run-time changes.

The parameter files given with `--params-file` are first checked by the same validator the offline
tools use (unknown keys, types, ranges, consistency), so a file is accepted or refused identically
online and offline. Then every schema entry is declared with a descriptor (type, range, read-only).
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
)
from rclpy.parameter import Parameter

from ftc_core.parameters.schema import (
    SCHEMA,
    SHARED,
    Param,
    ParameterError,
    check_consistency,
    check_value,
    load_parameter_file,
    node_params,
)

_TYPES = {
    "double": (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE),
    "integer": (ParameterType.PARAMETER_INTEGER, Parameter.Type.INTEGER),
    "bool": (ParameterType.PARAMETER_BOOL, Parameter.Type.BOOL),
    "string": (ParameterType.PARAMETER_STRING, Parameter.Type.STRING),
    "double_array": (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY),
    "string_array": (ParameterType.PARAMETER_STRING_ARRAY, Parameter.Type.STRING_ARRAY),
}
_ARRAYS = ("double_array", "string_array")


def params_files(argv: list[str]) -> list[str]:
    """The files of every `--params-file FILE` after `--ros-args` in argv."""
    files, in_ros_args = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--" and in_ros_args:
            in_ros_args = False
        elif in_ros_args and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def descriptor(param: Param) -> ParameterDescriptor:
    d = ParameterDescriptor(type=_TYPES[param.type][0], description=param.description,
                            read_only=param.read_only)
    if param.type == "double" and (param.min is not None or param.max is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=float(param.min) if param.min is not None else -1e308,
            to_value=float(param.max) if param.max is not None else 1e308)]
    if param.type == "integer" and (param.min is not None or param.max is not None):
        d.integer_range = [IntegerRange(from_value=int(param.min if param.min is not None else -2 ** 62),
                                        to_value=int(param.max if param.max is not None else 2 ** 62), step=1)]
    if param.type == "string" and param.choices:
        d.additional_constraints = "one of: " + ", ".join(param.choices)
    if param.type == "string_array" and param.choices:
        d.additional_constraints = "entries among: " + ", ".join(param.choices)
    return d


def declare_node_parameters(node, schema_node: str, argv: list[str]) -> dict[str, Any]:
    """Declare and validate every parameter of `schema_node`; return the values. Raises ParameterError."""
    for path in params_files(argv):
        load_parameter_file(path)                       # the offline validator: same verdict everywhere
    specs = node_params(schema_node)
    # rclpy hands every node the whole /** section: shared keys a node does not use are fine
    known = {p.name for p in specs} | {p.name for p in SCHEMA[SHARED]} | {"use_sim_time"}
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    for key in overrides:
        if key not in known:
            raise ParameterError(f"parameter '{key}': unknown key for node '{node.get_name()}'")
    values: dict[str, Any] = {}
    order = 3
    for param in specs:
        try:
            if param.type == "double_array" and not param.default:
                declared = node.declare_parameter(param.name, _TYPES[param.type][1], descriptor(param))
                value = declared.value if declared.value is not None else []
            else:
                value = node.declare_parameter(param.name, param.default, descriptor(param)).value
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            given = overrides.get(param.name)       # a -p override: say why in the schema's words
            if given is not None and given.value is not None:
                value = list(given.value) if param.type in _ARRAYS else given.value
                check_value(param, value, order)
            raise ParameterError(f"parameter '{param.name}': {exc}") from None
        if param.type in _ARRAYS:
            value = list(value)
        values[param.name] = check_value(param, value, order)
        if param.name == "order":
            order = values["order"]
    for param in specs:                                  # array lengths depend on order, known now
        values[param.name] = check_value(param, values[param.name], order)
    check_consistency(schema_node, values)
    return values


def validate_change(schema_node: str, values: dict[str, Any], changes: list[Parameter]) -> tuple[SetParametersResult, dict]:
    """Check `ros2 param set` changes against the schema and the other values; (result, accepted values)."""
    specs = {p.name: p for p in node_params(schema_node)}
    updated = dict(values)
    for change in changes:
        param = specs.get(change.name)
        if param is None:
            if change.name == "use_sim_time":
                continue
            return SetParametersResult(successful=False, reason=f"unknown parameter '{change.name}'"), {}
        value = change.value
        if param.type in _ARRAYS and value is not None:
            value = list(value)
        try:
            updated[change.name] = check_value(param, value, values["order"])
        except ParameterError as exc:
            return SetParametersResult(successful=False, reason=str(exc)), {}
    try:
        check_consistency(schema_node, updated)
    except ParameterError as exc:
        return SetParametersResult(successful=False, reason=str(exc)), {}
    return SetParametersResult(successful=True), updated
