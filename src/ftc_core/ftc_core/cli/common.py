"""What the console tools share: loading a parameter file with a one-line error, --set overrides, and JSON
output."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

from ftc_core.graph.exit_codes import EXIT_BAD_INPUT
from ftc_core.parameters.schema import (
    ParameterError,
    ParameterSet,
    load_parameter_file,
    parse_yaml,
)


def load_or_exit(path: str, prog: str, **overrides) -> ParameterSet:
    try:
        params = load_parameter_file(path)
        return params.with_overrides(**overrides) if overrides else params
    except ParameterError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None


def write_json(path: str | None, document: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(document, indent=2, allow_nan=False) + "\n")


def apply_settings(params: ParameterSet, assignments: Sequence[str]) -> ParameterSet:
    """--set NAME=VALUE (or NODE.NAME=VALUE), the value in YAML (kappa=[16.7, 4.9, 2.8, 0.15])."""
    for item in assignments:
        name, sep, value = item.partition("=")
        if not sep:
            raise ParameterError(f"--set {item!r}: expected NAME=VALUE")
        node, _, name = name.strip().rpartition(".")
        params = params.with_overrides(node or None, **{name: parse_yaml(value)})
    return params
