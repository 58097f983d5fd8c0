"""docs/parameters.md, generated from the schema: `python -m ftc_core.cli.parameter_docs > docs/parameters.md`."""

from __future__ import annotations

import json
import sys

from ftc_core.parameters.constraints import constraints
from ftc_core.parameters.schema import NODES, ROBOT_ADAPTER, SCHEMA, SHARED, SHARED_USE, Param
from ftc_core.parameters.tools import TOOLS
from ftc_core.scheme.models import builtin_models

COMMAND = "python -m ftc_core.cli.parameter_docs > docs/parameters.md"

INTRO = f"""\
<!-- Generated from the parameter schema (src/ftc_core/ftc_core/parameters/): do not edit.
     Regenerate with: {COMMAND} -->

# Parameters

Every parameter of the loop nodes (`config/*.yaml`, in the ROS 2 `ros__parameters` form) and of the
bag tools. The nodes declare each one with a descriptor carrying this description, its range and
whether it is read-only, so `ros2 param describe /diagnoser threshold` shows the same.

- **Constraints**: a closed range (`>=`, `<=`) is the descriptor's `floating_point_range` /
  `integer_range`; an open bound (`> 0`), array lengths and entry bounds, choices and the rules tying a
  key to others are in its `additional_constraints` (a range is closed). The node's schema check
  decides in every case; at run time rclpy refuses a value outside the range first, with its message.
- **Run time**: `yes` can be changed with `ros2 param set` (the change is checked, then applied at the
  next step); `no` is read-only, set at start-up only.
- **Integers for doubles**: a parameter file writes a double as a double (`window: 1` is refused:
  write `1.0`); a value typed on a command line or at run time (`-p threshold:=1`,
  `ros2 param set /diagnoser threshold 1`, `--set threshold=1`) is taken as that double.
- `n` is `order`.
"""


def _value(value) -> str:
    return f"`{json.dumps(value)}`"


def _row(param: Param, node: str, used_by: str | None = None) -> str:
    cells = [f"`{param.name}`", param.type.replace("_", " "), _value(param.default),
             constraints(param, node).text or "", "no" if param.read_only else "yes"]
    if used_by is not None:
        cells.append(used_by)
    cells.append(param.description.replace("|", "\\|"))
    return "| " + " | ".join(cells) + " |"


def _table(params: list[Param], node: str, shared: bool = False) -> list[str]:
    head = ["key", "type", "default", "constraints", "run time"] + (["used by"] if shared else []) + ["description"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for param in params:
        used_by = ", ".join(n for n in NODES + (ROBOT_ADAPTER,) if param.name in SHARED_USE[n]) if shared else None
        lines.append(_row(param, node, used_by))
    return lines


def render() -> str:
    lines = [INTRO, f"## Shared (`{SHARED}`)", "",
             "Given once for every node; each node declares the ones it uses.", ""]
    lines += _table(SCHEMA[SHARED], "*", shared=True)
    for node in NODES + (ROBOT_ADAPTER,):
        lines += ["", f"## {node}", ""] + _table(SCHEMA[node], node)
    for name, model in builtin_models().items():
        if model.parameters:
            lines += ["", f"## plant_sim, model `{name}`", "",
                      f"The {name} model's own `plant_sim` entries (with `model: {name}` only).", ""]
            lines += _table(list(model.parameters), "plant_sim")
    for tool, params in TOOLS.items():
        lines += ["", f"## {tool} (bag tool)", "",
                  f"Given with `-p key:=value` or a `{tool}:` section of a parameter file; all read-only.", ""]
        lines += _table(params, tool)
    return "\n".join(lines) + "\n"


def main() -> int:
    sys.stdout.write(render())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
