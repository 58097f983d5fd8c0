"""What the console tools share: loading a parameter file with a one-line error, and JSON output."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from ..params import ParameterError, ParameterSet, load_parameter_file

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3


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
