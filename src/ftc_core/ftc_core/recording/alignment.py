"""The loop topics of a recording as arrays on the steps they all hold.

Every topic is a sensor_msgs/msg/JointState with one message per step, matched on its ``header.stamp``;
only the steps present on all of them are kept (a run stopped early, or a truncated bag, leaves some
topics a step or a chunk short), with a warning when steps are dropped.

Time: stamps are integer nanoseconds. When they all lie on the grid of the run's dt (from the
parameters in the bag, else the gcd of the stamps), ``t = k * dt`` with ``k = stamp // dt_ns``:
exactly the float the simulator and the nodes compute (``stamp / 1e9`` differs from ``k * dt`` in
the last bit for about 1 step in 8).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ftc_core.graph import topics as T
from ftc_core.graph.cdr import deserialize_joint_state
from ftc_core.recording.codec import deserialize
from ftc_core.recording.reader import BagReader


def entry_columns(path: Path, topic: str, names: list[str], wanted: list[str]) -> list[int]:
    index = {name: i for i, name in enumerate(names)}
    missing = [w for w in wanted if w not in index]
    if missing:
        raise ValueError(f"{path}: topic {topic!r} lacks the entries {', '.join(missing)} "
                         f"(has: {', '.join(names) or 'none'})")
    return [index[w] for w in wanted]


def grid_time(ns: np.ndarray, dt_ns: int | None) -> tuple[np.ndarray, int | None]:
    """Seconds from integer ns: k * dt on the dt grid when every stamp lies on it."""
    if dt_ns is None or dt_ns <= 0 or (ns % dt_ns).any():
        dt_ns = int(np.gcd.reduce(ns)) if ns.size else 0
    if dt_ns > 1:
        return (ns // dt_ns) * (dt_ns / 1e9), dt_ns
    return ns / 1e9, None


def _layout(data: bytes) -> tuple[int, int, int, int, int] | None:
    """Byte offsets of one little-endian CDR JointState: (position offset, count, velocity offset,
    count, effort offset, count) collapsed to (pos_off, pos_n, eff_off, eff_n, end); None if the
    velocity array is not empty (not what the ftc_ros topics carry)."""
    if data[:2] != b"\x00\x01":
        return None
    mv = memoryview(data)[4:]
    u32 = lambda off: int.from_bytes(mv[off:off + 4], "little")   # noqa: E731
    off = 12 + u32(8)
    off += -off % 4
    count = u32(off)
    off += 4
    for _ in range(count):
        off += -off % 4
        off += 4 + u32(off)
    found = []
    for _ in range(3):
        off += -off % 4
        count = u32(off)
        off += 4
        if count:
            off += -off % 8
        found.append((off + 4, count))
        off += 8 * count
    if found[1][1]:
        return None
    return found[0][0], found[0][1], found[2][0], found[2][1], off + 4


def decode_joint_states(path: Path, topic: str, messages: list[bytes]
                        ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray]:
    """(stamp_ns, names, position (N, m), effort (N, m_e)) of one JointState topic. Messages of one
    topic normally share their layout (same names, same lengths): then the values are read as one
    strided array; otherwise message by message."""
    N = len(messages)
    if N == 0:
        return np.empty(0, np.int64), [], np.empty((0, 0)), np.empty((0, 0))
    first = messages[0]
    _, _, names, position, _, effort = deserialize_joint_state(first)
    layout = _layout(first)
    L = len(first)
    if layout is not None and all(len(m) == L for m in messages):
        pos_off, pos_n, eff_off, eff_n, end = layout
        raw = np.frombuffer(b"".join(messages), np.uint8).reshape(N, L)
        fixed = np.ones(L, bool)           # bytes that must be the same in every message
        fixed[4:12] = False                 # the stamp
        fixed[pos_off:pos_off + 8 * pos_n] = False
        fixed[eff_off:eff_off + 8 * eff_n] = False
        if end == L and (raw[:, fixed] == raw[0, fixed]).all():
            sec = raw[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
            nsec = raw[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
            pos = raw[:, pos_off:pos_off + 8 * pos_n].copy().view("<f8").astype(np.float64)
            eff = raw[:, eff_off:eff_off + 8 * eff_n].copy().view("<f8").astype(np.float64)
            return sec * 1_000_000_000 + nsec, names, pos.reshape(N, pos_n), eff.reshape(N, eff_n)
    stamps = np.empty(N, np.int64)
    cols: tuple[list[np.ndarray], list[np.ndarray]] = ([], [])
    for i, data in enumerate(messages):
        stamp, _, entry_names, position, _, effort = deserialize_joint_state(data)
        if entry_names != names:
            raise ValueError(f"{path}: entry names on {topic!r} change at message {i}")
        stamps[i] = stamp
        cols[0].append(position)
        cols[1].append(effort)
    arrays = []
    for label, col in zip(("position", "effort"), cols):
        width = col[0].size
        if any(a.size != width for a in col):
            raise ValueError(f"{path}: {topic!r} {label} changes length between messages")
        arrays.append(np.array(col, float).reshape(N, width))
    return stamps, names, arrays[0], arrays[1]



@dataclass
class AlignedSteps:
    """K steps present on every one of some JointState topics: per topic its entry names and its values
    (the effort of the command, the position of the others), one row per step."""
    path: Path
    stamp_ns: np.ndarray               # (K,) int64, increasing
    t: np.ndarray                      # (K,) s
    dt: float                          # NaN: unknown
    fault_time: float                  # first True on /ftc/plant/fault (inf: none, or no such topic)
    names: dict[str, list[str]]
    values: dict[str, np.ndarray]      # (K, entries)

    def entries(self, topic: str, wanted: Sequence[str]) -> np.ndarray:
        """(K, len(wanted)) of ``topic``, the columns of the named entries (ValueError naming the missing ones)."""
        return self.values[topic][:, entry_columns(self.path, topic, self.names[topic], list(wanted))]


def _decoded(path: Path, topic: str, messages: list[bytes]) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(stamp_ns, names, values) of one loop topic, the values' width checked against the names."""
    stamps, names, position, effort = decode_joint_states(path, topic, messages)
    if stamps.size == 0:
        raise ValueError(f"{path}: topic {topic!r} has no messages")
    field_name, values = ("effort", effort) if topic == T.COMMAND else ("position", position)
    if values.shape[1] != len(names):
        raise ValueError(f"{path}: topic {topic!r} has {len(names)} names but {values.shape[1]} "
                         f"{field_name} entries (the values go in {field_name})")
    return stamps, names, values


def _common_steps(path: Path, stamps: dict[str, np.ndarray]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stamps on every topic and, per topic, the index of each one's first message."""
    uniq: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    duplicates = []
    common = None
    for topic, ns in stamps.items():
        if (np.diff(ns) > 0).all():          # the usual case, without sorting
            u_ns, first = ns, np.arange(ns.size)
        else:
            u_ns, first = np.unique(ns, return_index=True)
        if u_ns.size != ns.size:
            duplicates.append(f"{topic}: {ns.size - u_ns.size}")
        uniq[topic] = (u_ns, first)
        if common is None:
            common = u_ns
        elif not np.array_equal(common, u_ns):
            common = np.intersect1d(common, u_ns, assume_unique=True)
    if duplicates:
        warnings.warn(f"{path}: repeated stamps (first message kept): {'; '.join(duplicates)}", stacklevel=4)
    if common.size == 0:
        raise ValueError(f"{path}: no step is present on all of {', '.join(stamps)}")
    if any(u_ns.size != common.size for u_ns, _ in uniq.values()):
        union = np.unique(np.concatenate([u_ns for u_ns, _ in uniq.values()]))
        counts = ", ".join(f"{topic} {u_ns.size}" for topic, (u_ns, _) in uniq.items())
        warnings.warn(f"{path}: dropped {union.size - common.size} steps missing on some loop topic, "
                      f"kept the {common.size} steps on all of them (steps per topic: {counts})", stacklevel=4)
    return common, {topic: first[np.searchsorted(u_ns, common)] for topic, (u_ns, first) in uniq.items()}


def _time_axis(stamps: np.ndarray, dt: float | None) -> tuple[np.ndarray, float, int | None]:
    """(t, dt, grid ns or None) of the common stamps; ``dt`` the recorded parameter, if any."""
    dt_ns = int(round(dt * 1e9)) if dt is not None else None
    t, grid = grid_time(stamps, dt_ns)
    if dt is not None and grid == dt_ns:
        return t, float(dt), grid
    if grid is not None:
        return t, grid / 1e9, grid
    return t, float(np.median(np.diff(t))) if t.size > 1 else math.nan, None


def _fault_time(messages: tuple[np.ndarray, list[bytes]], grid: int | None) -> float:
    """The log time of the first True on the latched fault topic, on the step grid when it lies on it."""
    rise = next((int(ns) for ns, data in zip(*messages) if deserialize(T.BOOL, data).data), None)
    if rise is None:
        return math.inf
    return (rise // grid) * (grid / 1e9) if grid is not None and rise % grid == 0 else rise / 1e9


def align_steps(reader: BagReader, topics: Sequence[str], dt: float | None) -> AlignedSteps:
    """Read ``topics`` (JointState, one message per step) and /ftc/plant/fault in one pass and keep the
    steps on all of them. ``dt``: the run's recorded sampling period (None: from the stamps).

    Raises :class:`ftc_core.recording.reader.TopicNotFoundError` (one line) for a missing topic,
    ValueError for one of another type, without messages, when no step is complete or when the stamps are
    off the grid of the recorded ``dt`` (forged or mismatched parameters); warns about
    dropped steps, repeated stamps and a missing /ftc/plant/fault (fault time then +inf)."""
    topics = reader.check_topics(topics)
    for topic in topics:
        if reader.topics[topic][0] != T.JOINT_STATE:
            raise ValueError(f"topic {topic!r} in {reader.path} is {reader.topics[topic][0]}, "
                             f"not {T.JOINT_STATE}")
    has_fault = T.PLANT_FAULT in reader.topics
    raw = reader.topic_messages(topics + ([T.PLANT_FAULT] if has_fault else []))
    decoded = {topic: _decoded(reader.path, topic, raw[topic][1]) for topic in topics}
    stamps, rows = _common_steps(reader.path, {topic: d[0] for topic, d in decoded.items()})
    recorded_dt = dt
    t, dt, grid = _time_axis(stamps, dt)
    if recorded_dt is not None and stamps.size > 1 and dt != recorded_dt:
        raise ValueError(f"{reader.path}: its stamps are not on the grid of its recorded dt = {recorded_dt:g} s "
                         f"(they are {dt:g} s apart): its parameters do not belong to this recording")
    if has_fault:
        fault_time = _fault_time(raw[T.PLANT_FAULT], grid)
    else:
        warnings.warn(f"{reader.path}: no topic {T.PLANT_FAULT!r}: fault time unknown (taken as none)",
                      stacklevel=3)
        fault_time = math.inf
    return AlignedSteps(path=reader.path, stamp_ns=stamps, t=t, dt=dt, fault_time=fault_time,
                        names={topic: d[1] for topic, d in decoded.items()},
                        values={topic: d[2][rows[topic]] for topic, d in decoded.items()})
