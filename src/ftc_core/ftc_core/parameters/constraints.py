"""What a schema entry allows, in the two forms that describe it: the closed range a ROS 2
ParameterDescriptor can carry, and words for the rest (the descriptor's additional_constraints and
docs/parameters.md). The schema's own check (`check_value`) stays the authority; these only say it.

A FloatingPointRange is closed: an open bound (`> 0`) goes into the words only, never into the range
(a range from 0 would admit 0; one from the smallest double would read as noise). The range then
carries the closed bounds, with the missing side infinite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ftc_core.parameters.schema import N1, OVERRIDE_LENGTHS, RELATIONS, N, Param

INT64 = (-2 ** 63, 2 ** 63 - 1)


@dataclass(frozen=True)
class Constraints:
    range: tuple[float, float] | None   # closed [from, to] for a double or integer scalar, else None
    words: str                           # what the range cannot say ('' when nothing)

    @property
    def text(self) -> str:
        """Everything in words: the range too (for the documentation)."""
        parts = [_range_words(*self.range)] if self.range else []
        return "; ".join(parts + ([self.words] if self.words else []))


def _number(v: float) -> str:
    return f"{v:g}"


def _range_words(low: float, high: float) -> str:
    bounded = [f">= {_number(low)}" if math.isfinite(low) and low != INT64[0] else "",
               f"<= {_number(high)}" if math.isfinite(high) and high != INT64[1] else ""]
    return " and ".join(b for b in bounded if b)


def _entry_bounds(param: Param) -> str:
    """Bounds of the value (every entry, for arrays), in words."""
    parts = []
    if param.positive:
        parts.append("> 0")
    if param.min is not None:
        parts.append(f">= {_number(param.min)}")
    if param.max is not None:
        parts.append(f"<= {_number(param.max)}")
    return " and ".join(parts)


def _choice(value: str) -> str:
    return value or '""'


def _length_words(param: Param) -> str:
    length = OVERRIDE_LENGTHS.get(param.name, param.length)
    words = {N: "n entries (n = order)", N1: "n + 1 entries (n = order)"}.get(length, "")
    if words and param.name in OVERRIDE_LENGTHS:
        words += " or none"
    return words


def constraints(param: Param, node: str = "*") -> Constraints:
    """The range and the words of one schema entry (with the rules that tie it to others in `node`)."""
    allowed = _own_constraints(param)
    relation = RELATIONS.get((node, param.name)) or RELATIONS.get(("*", param.name))
    if relation:
        return Constraints(allowed.range, "; ".join(w for w in (allowed.words, relation) if w))
    return allowed


def _own_constraints(param: Param) -> Constraints:
    if param.type in ("double", "integer"):
        low = param.min if param.min is not None else None
        high = param.max if param.max is not None else None
        words = "> 0" if param.positive else ""
        if low is None and high is None:
            return Constraints(None, words)
        if param.type == "integer":
            return Constraints((int(low) if low is not None else INT64[0],
                                int(high) if high is not None else INT64[1]), words)
        return Constraints((float(low) if low is not None else -math.inf,
                            float(high) if high is not None else math.inf), words)
    if param.type == "string":
        return Constraints(None, "one of: " + ", ".join(_choice(c) for c in param.choices) if param.choices else "")
    if param.type == "string_array":
        return Constraints(None, "entries among: " + ", ".join(param.choices) if param.choices else "")
    if param.type == "double_array":
        bounds = _entry_bounds(param)
        parts = [f"every entry {bounds}" if bounds else "", _length_words(param)]
        return Constraints(None, "; ".join(p for p in parts if p))
    return Constraints(None, "")
