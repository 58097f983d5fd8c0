"""Fault snapshots (no ROS): the last `before` seconds of the graph's messages in a ring of bounded
memory and, once the fault flag rises at t_d, the messages of [t_d - before, t_d + after] as one bag.

Memory: the ring holds at most `max_bytes`, counted as each message's serialized size plus
ENTRY_OVERHEAD (the Python objects that hold it); beyond that the oldest messages go first, even inside
the `before` window (counted in `evicted_early`). Besides the ring, the last message of each latched
topic that left it is kept (a few hundred bytes), so that a snapshot starts with the fault flag, the
law and the observer mode as they were when its window opened.

Time is simulated time in ns: the header stamp of a stamped message, else the newest /clock. When it
goes back on a loop topic (a realtime plant restarted) with no window open, the ring starts again.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from ftc_core.recording.bag_writer import BagWriter

#: Bytes a ring entry costs beyond its payload: a 3-tuple (64), a bytes object's header (33), a stamp int (32)
#: as sys.getsizeof reports them on CPython 3.12, and the deque's slot (8), rounded up.
ENTRY_OVERHEAD = 144
#: Held beyond `before`: the flag is seen a step or two after the newest loop message, whose stamp trims the ring.
MARGIN_NS = 100_000_000


@dataclass(frozen=True)
class Window:
    detection_ns: int
    start_ns: int
    end_ns: int


class SnapshotRing:
    """The ring and the window around one detection at a time.

    ``end_topics``: the stamped topics whose messages must all have reached the window's end before
    it is complete (the loop topics)."""

    def __init__(self, before_s: float, after_s: float, max_bytes: int, latched: Iterable[str],
                 end_topics: Iterable[str]):
        self.before_ns = round(before_s * 1e9)
        self.after_ns = round(after_s * 1e9)
        self.max_bytes = int(max_bytes)
        self._latched = set(latched)
        self._entries: deque[tuple[int, str, bytes]] = deque()
        self.bytes = 0                  # what the ring holds, counted as described in the module doc
        self.evicted_early = 0          # messages of an open window dropped to stay within max_bytes
        self._latched_before: dict[str, tuple[int, bytes]] = {}
        self._newest = {topic: None for topic in end_topics}
        self.window: Window | None = None
        self.restarts = 0               # times the loop's time went back (the ring started again)

    def add(self, topic: str, data: bytes, log_ns: int) -> None:
        newest = self._newest.get(topic, -1)
        if newest is not None and log_ns < newest - self.before_ns - MARGIN_NS and self.window is None:
            self._restart()
        self._entries.append((log_ns, topic, data))
        self.bytes += len(data) + ENTRY_OVERHEAD
        if topic in self._newest and (self._newest[topic] is None or log_ns > self._newest[topic]):
            self._newest[topic] = log_ns
        self._trim(self.newest_ns())

    def _restart(self) -> None:
        """Time went back on a loop topic (a realtime plant restarted): what the ring holds is of the run
        before, and its stamps would trim every new message. Start again, keeping the latched values."""
        for log_ns, topic, data in self._entries:
            if topic in self._latched:
                self._latched_before[topic] = (log_ns, data)
        self._entries.clear()
        self.bytes = 0
        self._newest = dict.fromkeys(self._newest)
        self.restarts += 1

    def newest_ns(self) -> int:
        stamps = [t for t in self._newest.values() if t is not None]
        return max(stamps) if stamps else (self._entries[-1][0] if self._entries else 0)

    def _trim(self, now_ns: int) -> None:
        keep_from = self.window.start_ns if self.window is not None else now_ns - self.before_ns - MARGIN_NS
        entries = self._entries
        while entries and (entries[0][0] < keep_from or self.bytes > self.max_bytes):
            log_ns, topic, data = entries.popleft()
            self.bytes -= len(data) + ENTRY_OVERHEAD
            if log_ns >= keep_from:
                self.evicted_early += 1
            if topic in self._latched:
                self._latched_before[topic] = (log_ns, data)

    def detect(self, detection_ns: int) -> bool:
        """Open a window around `detection_ns` (False: one is open already)."""
        if self.window is not None:
            return False
        self.window = Window(detection_ns, detection_ns - self.before_ns, detection_ns + self.after_ns)
        self.evicted_early = 0
        return True

    def complete(self) -> bool:
        """Every end topic has reached the end of the open window."""
        return self.window is not None and all(t is not None and t >= self.window.end_ns
                                               for t in self._newest.values())

    def take(self) -> tuple[Window, list[tuple[int, str, bytes]]]:
        """The open window and its messages in arrival order (first the latched values from before it),
        and close it; the ring keeps what came after."""
        window, self.window = self.window, None
        assert window is not None, "no window is open"
        latched = [(t, topic, data) for topic, (t, data) in self._latched_before.items()]
        inside = [e for e in self._entries if window.start_ns <= e[0] <= window.end_ns]
        return window, sorted(latched) + inside


def snapshot_name(detection_ns: int) -> str:
    """The file name of the snapshot of a detection at that simulated time: snapshot_t0002.808000s.mcap."""
    return f"snapshot_t{detection_ns / 1e9:011.6f}s.mcap"


def write_snapshot(directory: Path, window: Window, messages, topics: dict[str, tuple[str, list]],
                   metadata: dict[str, dict[str, str]]) -> Path:
    """Write the messages as a bag in `directory`, named by the detection time: into `.writing/` first, then
    renamed, so that a reader never sees half a snapshot. `topics`: {topic: (type, [QosProfile])}."""
    aside_dir = directory / ".writing"
    aside_dir.mkdir(parents=True, exist_ok=True)
    name = snapshot_name(window.detection_ns)
    aside = aside_dir / name
    meta = {k: dict(v) for k, v in metadata.items()}
    meta["ftc_ros_snapshot"] = {"detection_time": f"{window.detection_ns / 1e9:.9f}",
                                "window_start": f"{window.start_ns / 1e9:.9f}",
                                "window_end": f"{window.end_ns / 1e9:.9f}", **meta.get("ftc_ros_snapshot", {})}
    with BagWriter(aside, metadata=meta, flush_interval=None) as writer:
        for topic in sorted(topics):         # every channel, even one that sent nothing in the window
            writer.add_topic(topic, *topics[topic])
        for log_ns, topic, data in messages:
            writer.write(topic, data, log_ns)
    final = directory / name
    os.replace(aside, final)
    try:
        aside_dir.rmdir()
    except OSError:                     # another snapshot is being written there
        pass
    return final
