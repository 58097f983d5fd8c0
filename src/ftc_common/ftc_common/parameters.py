"""Declaring a node's parameters from the ftc_core schema, and validating run-time changes.

The parameter files given with `--params-file` are first checked by the same validator the offline
tools use (unknown keys, types, ranges, consistency), so a file is accepted or refused identically
online and offline. Every value (file or `-p`) is then checked by the schema before it is declared,
so a refusal names the key in the schema's words, and every entry is declared with a descriptor
(description, range, read-only: what `ros2 param describe` shows).

Integers for doubles: a file writes a double as a double (the offline loader refuses `window: 1`);
a value typed with `-p threshold:=1` or `ros2 param set /diagnoser threshold 1` is taken as 1.0.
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
from rclpy.parameter import Parameter

from ftc_core.parameters.constraints import constraints
from ftc_core.parameters.schema import SCHEMA, SHARED, Param, ParameterError, check_value, model_name
from ftc_core.scheme.parameter_set import check_consistency, load_parameter_file, node_params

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


def descriptor(param: Param, node: str = "*") -> ParameterDescriptor:
    """Type, description, read-only and what the schema allows in `node` (a closed range when there
    is one; the rest, open bounds included, in additional_constraints)."""
    allowed = constraints(param, node)
    d = ParameterDescriptor(type=_TYPES[param.type][0], description=param.description,
                            read_only=param.read_only, additional_constraints=allowed.words)
    if allowed.range and param.type == "double":
        d.floating_point_range = [FloatingPointRange(from_value=allowed.range[0], to_value=allowed.range[1])]
    if allowed.range and param.type == "integer":
        d.integer_range = [IntegerRange(from_value=allowed.range[0], to_value=allowed.range[1], step=1)]
    return d


def given_value(param: Param, parameter: Parameter | None) -> Any:
    """The Python value of a `-p`/file override for `param` (None: not given); integers for doubles
    as doubles. An empty list comes from rcl untyped: for an array it is the empty array."""
    if parameter is None:
        return None
    value = parameter.value
    if param.type in _ARRAYS and value is None:
        return []
    if param.type in _ARRAYS and not isinstance(value, (str, bytes)) and hasattr(value, "__iter__"):
        return [float(v) if param.type == "double_array" and _is_int(v) else v for v in value]
    return float(value) if param.type == "double" and _is_int(value) else value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def declare(node, param: Param, value: Any, schema_node: str = "*") -> Any:
    """Declare `param` with its descriptor and an already checked `value` (overrides ignored: the
    value is the override, checked and typed). An empty array is declared by its type."""
    described = descriptor(param, schema_node)
    if param.type in _ARRAYS and not value:
        node.declare_parameter(param.name, _TYPES[param.type][1], described, ignore_override=True)
        return []
    return node.declare_parameter(param.name, value, described, ignore_override=True).value


def declare_node_parameters(node, schema_node: str, argv: list[str]) -> dict[str, Any]:
    """Check and declare every parameter of `schema_node`; return the values. Raises ParameterError."""
    for path in params_files(argv):
        load_parameter_file(path)                       # the offline validator: same verdict everywhere
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    model = None
    if schema_node == "plant_sim":                      # the model's own parameters join the plant's
        model = model_name({"model": overrides["model"].value} if "model" in overrides else {})
    specs = node_params(schema_node, model)
    # rclpy hands every node the whole /** section: shared keys a node does not use are fine
    known = {p.name for p in specs} | {p.name for p in SCHEMA[SHARED]} | {"use_sim_time"}
    for key in overrides:
        if key not in known:
            raise ParameterError(f"parameter '{key}': unknown key for node '{node.get_name()}'")
    values: dict[str, Any] = {}
    for param in specs:                                 # `order` comes before the arrays sized by it
        given = given_value(param, overrides.get(param.name))
        value = param.default if given is None else given
        values[param.name] = check_value(param, value, values.get("order", 3), integer_doubles=True)
    check_consistency(schema_node, values)
    for param in specs:
        values[param.name] = declare(node, param, values[param.name], schema_node)
        if param.type in _ARRAYS:
            values[param.name] = list(values[param.name])
    return values


def doubles_from_integers(schema_node: str, changes: list[Parameter]) -> list[Parameter]:
    """`ros2 param set /diagnoser threshold 1` sends an INTEGER: a pre-set callback (it runs before
    rclpy's type check) makes it the DOUBLE the parameter is declared as."""
    types = {p.name: p.type for p in node_params(schema_node)}
    converted = []
    for change in changes:
        kind = types.get(change.name)
        if kind == "double" and change.type_ == Parameter.Type.INTEGER:
            change = Parameter(change.name, Parameter.Type.DOUBLE, float(change.value))
        elif kind == "double_array" and change.type_ == Parameter.Type.INTEGER_ARRAY:
            change = Parameter(change.name, Parameter.Type.DOUBLE_ARRAY, [float(v) for v in change.value])
        converted.append(change)
    return converted


def changed_values(schema_node: str, values: dict[str, Any], changes: list[Parameter]) -> dict[str, Any]:
    """`values` with `changes` applied, each checked by the schema and all together by the consistency
    rules. Raises ParameterError."""
    specs = {p.name: p for p in node_params(schema_node)}
    updated = dict(values)
    for change in changes:
        param = specs.get(change.name)
        if param is None:
            if change.name == "use_sim_time":
                continue
            raise ParameterError(f"unknown parameter '{change.name}'")
        value = change.value
        if param.type in _ARRAYS and value is not None:
            value = list(value)
        updated[change.name] = check_value(param, value, values["order"], integer_doubles=True)
    check_consistency(schema_node, updated)
    return updated


def validate_change(schema_node: str, values: dict[str, Any], changes: list[Parameter]) -> SetParametersResult:
    """The on-set verdict on `ros2 param set` changes: accepted, or refused with the reason. Changes nothing."""
    try:
        changed_values(schema_node, values, changes)
    except ParameterError as exc:
        return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)
