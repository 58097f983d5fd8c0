"""A parameter file read against the schema and the plant model it names.

The schema (ftc_core.parameters.schema) knows every node's own parameters; the model a plant_sim
section names (scheme/models.py) adds its own parameters, its order and its checks. This module joins
the two: `load_parameter_file` and `parse_parameters` give a `ParameterSet` whose every value has been
checked, the model's included, so a preset means the same thing online and offline. It sits above the
schema and beside the models so that the schema itself knows no model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from ftc_core.parameters.schema import (
    NODES,
    ROBOT_ADAPTER,
    SCHEMA,
    SHARED,
    SHARED_USE,
    TOOL_SECTIONS,
    Param,
    ParameterError,
    check_relations,
    check_value,
    model_name,
    parse_yaml,
)


def node_params(node: str, model: str | None = None) -> list[Param]:
    """Every parameter a node declares: its shared ones first, then its own (own_params)."""
    shared = {p.name: p for p in SCHEMA[SHARED]}
    return [shared[name] for name in SHARED_USE[node]] + own_params(node, model)


def own_params(node: str, model: str | None = None) -> list[Param]:
    """A node's own section of the schema and, for plant_sim, the parameters of the model named `model`."""
    extra = list(model_class(model).parameters) if node == "plant_sim" and model is not None else []
    return SCHEMA[node] + extra


def model_class(name: str):
    """The Model subclass `name` names (scheme/models.py); ParameterError when there is none."""
    from ftc_core.scheme.models import resolve_model  # its compiled kernels: built when a model is first named
    return resolve_model(name)


def check_model_order(model: str, order: int) -> None:
    fixed = model_class(model).order
    if fixed is not None and order != fixed:
        raise ParameterError(f"parameter 'order': the {model} model has order {fixed}, got {order}")


def check_consistency(node: str, values: Mapping[str, Any]) -> None:
    """The schema's relations between one node's values, then, for plant_sim, the model's order, its
    own checks and its constants (built once, at load time)."""
    check_relations(node, values)
    if node == "plant_sim":
        check_model_order(values["model"], values["order"])
        model_class(values["model"]).check(values)
        model_class(values["model"])(values)


@dataclass
class ParameterSet:
    """A validated parameter file: per node, every declared parameter with its value."""
    nodes: dict[str, dict[str, Any]]
    source: str = ""               # the file's text, kept for bag metadata
    path: str = ""
    extra: dict[str, dict[str, Any]] = field(default_factory=dict)   # tool sections (unchecked), robot_adapter

    def __getitem__(self, node: str) -> dict[str, Any]:
        return self.nodes[node]

    def with_overrides(self, node: str | None = None, **values) -> ParameterSet:
        """A copy with some values replaced (in every node that uses them when node is None), re-validated.
        The values are typed ones (`--set`, code): an integer for a double is that double."""
        sections = {k: dict(v) for k, v in self.nodes.items()}
        for name, value in values.items():
            targets = [node] if node else [n for n in NODES if name in sections[n]]
            if not targets:
                raise ParameterError(f"parameter '{name}': no node has it")
            for target in targets:
                param = next((p for p in node_params(target, sections[target].get("model")) if p.name == name), None)
                if param is None:
                    raise ParameterError(f"parameter '{target}.{name}': unknown")
                sections[target][name] = check_value(param, value, sections[target]["order"], f"{target}.",
                                                     integer_doubles=True)
        for target in NODES:
            check_consistency(target, sections[target])
        return ParameterSet(sections, self.source, self.path, self.extra)


def parse_parameters(document: Any, source: str = "", path: str = "") -> ParameterSet:
    """Validate a parsed ROS 2 parameter document; fill defaults; raise ParameterError naming the key."""
    if not isinstance(document, dict):
        raise ParameterError("parameter file: expected a mapping of node names to 'ros__parameters'")
    raw: dict[str, dict[str, Any]] = {}
    for section, body in document.items():
        name = str(section).lstrip("/") if section != SHARED else SHARED
        if name not in SCHEMA and name not in TOOL_SECTIONS:
            raise ParameterError(f"section '{section}': unknown node (known: {SHARED}, "
                                 f"{', '.join(NODES + (ROBOT_ADAPTER,) + TOOL_SECTIONS)})")
        if not isinstance(body, dict) or set(body) != {"ros__parameters"} or not isinstance(body["ros__parameters"], dict):
            raise ParameterError(f"section '{section}': expected exactly one key 'ros__parameters' holding a mapping")
        raw[name] = body["ros__parameters"]
    shared_raw = dict(raw.get(SHARED, {}))
    shared_raw.pop("use_sim_time", None)   # a ROS parameter every node has; not part of the scheme
    shared_known = {p.name: p for p in SCHEMA[SHARED]}
    for key in shared_raw:
        if key not in shared_known:
            raise ParameterError(f"parameter '{SHARED}.{key}': unknown key")
    order = shared_raw.get("order", shared_known["order"].default)
    order = check_value(shared_known["order"], order, 3, f"{SHARED}.")
    nodes: dict[str, dict[str, Any]] = {}
    for node in NODES:
        own = dict(raw.get(node, {}))
        own.pop("use_sim_time", None)
        model = model_name(own) if node == "plant_sim" else None
        if model is not None:
            check_model_order(model, order)          # before the arrays it sizes
        specs = node_params(node, model)
        known = {p.name: p for p in specs}
        for key in own:
            if key not in known:
                raise ParameterError(f"parameter '{node}.{key}': unknown key")
        values: dict[str, Any] = {}
        for param in specs:
            if param.name in own:
                value, where = own[param.name], f"{node}."
            elif param.name in shared_raw:
                value, where = shared_raw[param.name], f"{SHARED}."
            else:
                value, where = param.default, f"{node}."
            values[param.name] = check_value(param, value, order, where)
        check_consistency(node, values)
        nodes[node] = values
    if ROBOT_ADAPTER in raw:                          # checked like a loop node's, kept beside the tool sections
        own = dict(raw[ROBOT_ADAPTER])
        own.pop("use_sim_time", None)
        known = {p.name: p for p in node_params(ROBOT_ADAPTER)}
        for key in own:
            if key not in known:
                raise ParameterError(f"parameter '{ROBOT_ADAPTER}.{key}': unknown key")
        values = {p.name: check_value(p, own.get(p.name, shared_raw.get(p.name, p.default)), order,
                                      f"{ROBOT_ADAPTER}." if p.name in own or p.name not in shared_raw else f"{SHARED}.")
                  for p in known.values()}
        check_consistency(ROBOT_ADAPTER, values)
    extra = {k: v for k, v in raw.items() if k in TOOL_SECTIONS or k == ROBOT_ADAPTER}
    return ParameterSet(nodes, source, path, extra)


def load_parameter_file(path: str | Path) -> ParameterSet:
    """Read and validate a ROS 2 parameter YAML file (the one format of nodes and tools)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ParameterError(f"parameter file '{path}': {exc.strerror or exc}") from None
    try:
        document = parse_yaml(text)
    except yaml.YAMLError as exc:
        raise ParameterError(f"parameter file '{path}': not valid YAML ({exc})") from None
    try:
        return parse_parameters(document, text, str(path))
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
