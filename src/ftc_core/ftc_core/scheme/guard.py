"""The divergence guard: a state, an estimate or a command that leaves its bound or goes non-finite
stops the run with one line saying what, where and when (the nodes, the simulator and the tools share it)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class Divergence(RuntimeError):
    """A state left its bound or went non-finite; the message says what, where and when."""


class Bounds(NamedTuple):
    """The guard's bounds in the compiled loops: per plant state (the model's), on the observer's state, on |u|."""
    plant_state: np.ndarray
    observer_state: float
    command: float


def guard_message(block: str, name: str, value: float, bound: float, t: float, step: int) -> str:
    return (f"diverged at t = {t:.6g} s (step {step}): {block} {name} = {value:.3g} is "
            f"{'not finite' if not np.isfinite(value) else f'outside |.| <= {bound:g}'}")


@njit(cache=True, error_model="numpy")
def within_bound(values, bound):
    """The guard's test: every entry finite and |.| <= bound (False for NaN)."""
    for v in values:
        if not abs(v) <= bound:
            return False
    return True


@njit(cache=True, error_model="numpy")
def within_bounds(values, bounds):
    """within_bound with a bound per entry."""
    for i in range(values.size):
        if not abs(values[i]) <= bounds[i]:
            return False
    return True


def check_bound(block: str, names, values: np.ndarray, bound, t: float, step: int) -> str | None:
    """The guard: a message for the first entry that is non-finite or beyond `bound` (one number, or one
    per entry), else None."""
    values = np.atleast_1d(np.asarray(values, float))
    if np.ndim(bound) == 0:                  # the nodes' case, once a step: no array of bounds to build
        if within_bound(values, float(bound)):
            return None
        bounds = np.full(values.shape, float(bound))
    else:
        bounds = np.ascontiguousarray(np.broadcast_to(np.asarray(bound, float), values.shape))
        if within_bounds(values, bounds):
            return None
    bad = ~np.isfinite(values) | (np.abs(values) > bounds)
    if not bad.any():
        return None
    i = int(np.flatnonzero(bad)[0])
    return guard_message(block, names[i] if i < len(names) else f"[{i}]", float(values[i]), float(bounds[i]), t,
                         step)
