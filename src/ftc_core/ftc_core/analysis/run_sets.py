"""Which recordings belong together (no ROS): the runs of one ftc-tune set, and a bag with the parameter
file ftc-replay runs its live nodes with.

A set is refused, in one line naming the two bags and what differs, when its runs are of different
plant models, orders or sampling periods, or (where the recorded e0 is tuned on, not recomputed) of
different observer constants: thresholds of one cannot be set from the P of another. The same bag given
twice (by two paths, or two copies) is counted once: bags are told apart by the content of their file.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ftc_core.scheme.parameter_set import ParameterSet

#: Observer keys that say how a run was driven, not what its e0 is made of.
RUN_CONTROL = frozenset({"duration", "lockstep", "loop_nodes", "input_timeout", "wait_for_recorder",
                         "wait_for_snapshot", "ftc_enabled", "initial_estimate", "initial_filter"})


class SetMismatch(ValueError):
    """Recordings (or a recording and a parameter file) that do not belong together (one line)."""


def _plant(params: ParameterSet) -> tuple[str, int, float]:
    p = params["plant_sim"]
    return str(p.get("model")), int(p["order"]), float(p["dt"])


def differences(a: ParameterSet, b: ParameterSet, constants: bool = True) -> list[str]:
    """What differs between two runs' parameters that matters: the plant model, the order, dt, and with
    `constants` the observer's constants; each as 'name a vs b'."""
    found = [f"{name} {x!r} vs {y!r}" for name, x, y in zip(("model", "order", "dt"), _plant(a), _plant(b)) if x != y]
    if constants and not found:
        for key in sorted(set(a["observer"]) - RUN_CONTROL - {"order", "dt"}):
            if a["observer"][key] != b["observer"].get(key):
                found.append(f"observer.{key} {a['observer'][key]!r} vs {b['observer'].get(key)!r}")
    return found


def _said(found: list[str]) -> str:
    return ", ".join(found[:3]) + (f" (and {len(found) - 3} more)" if len(found) > 3 else "")


def check_one_set(runs: Sequence[tuple[str, ParameterSet | None]], constants: bool = True) -> None:
    """Raise SetMismatch for the first run (path, recorded parameters) that does not belong with the first
    run that recorded its parameters. Runs without parameters are left to the checks of their data (dt)."""
    known = [(path, params) for path, params in runs if params is not None]
    for path, params in known[1:]:
        found = differences(known[0][1], params, constants)
        if found:
            raise SetMismatch(f"{path} does not belong in one set with {known[0][0]}: {_said(found)}; "
                              "tune them separately")


def check_replay_parameters(bag: str, recorded: ParameterSet | None, given: ParameterSet, given_name: str) -> None:
    """A replay's parameter file must be of the recording's plant (model, order, dt): the live nodes would
    otherwise run another scheme on its data. Other constants may differ: that is what a replay tries."""
    if recorded is None:
        return
    found = differences(recorded, given, constants=False)
    if found:
        raise SetMismatch(f"{given_name} is not of the plant {bag} recorded: {_said(found)} "
                          "(recording vs file)")


def file_digest(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def distinct_recordings(paths: Iterable[Path], mcap_file=lambda p: p) -> tuple[list[Path], list[tuple[Path, Path]]]:
    """(the paths with each recording once, [(a path left out, the path it repeats)]), recordings told apart
    by the content of their file (`mcap_file(path)`: the .mcap file of a bag directory)."""
    kept: list[Path] = []
    repeated: list[tuple[Path, Path]] = []
    seen: dict[str, Path] = {}
    for path in paths:
        digest = file_digest(mcap_file(path))
        if digest in seen:
            repeated.append((path, seen[digest]))
        else:
            seen[digest] = path
            kept.append(path)
    return kept, repeated
