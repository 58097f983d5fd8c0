"""What a bag player publishes and when, without ROS: the recorded messages grouped into steps (one
group per log time), and the two ways of pacing them.

- **rate**: the wall clock. Step i is due once ``(t_i - t_0) / rate`` seconds have passed since the
  start (``ros2 bag play --rate``).
- **follow** (lockstep): as fast as the consumers follow. Step i is due once the followed topic (a
  live node's output, e.g. the diagnoser's evaluation) has reached the step ``lead`` groups before
  it. A lockstep node accepts inputs only a few dozen steps ahead of the step it waits for, so the
  player must not run further ahead than that.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

from ftc_core.graph.topics import CLOCK, PLAYED_TOPICS
from ftc_core.recording.reader import BagReader

class PlaybackError(ValueError):
    """A bag that cannot be played as asked (missing topic, nothing to play)."""


@dataclass
class Playback:
    """The messages of ``topics`` in a recording, grouped by log time (ns, simulated time)."""

    times: list[int]                                        # one per step, increasing
    groups: list[list[tuple[str, bytes]]]                   # (topic, cdr) of each step, in file order
    types: dict[str, str]                                   # topic -> type name
    qos: dict[str, list]                                    # topic -> recorded offered QoS profiles
    truncated: bool = False
    counts: dict[str, int] = field(default_factory=dict)    # topic -> messages to play
    incomplete: str = ""                                    # why the recording is not whole ('' if it is)
    dropped: int = 0                                        # steps after a gap, not played

    @classmethod
    def from_bag(cls, path, topics=PLAYED_TOPICS, until_gap: bool = False) -> "Playback":
        """Read the messages to play. Raises PlaybackError naming the bag when a topic is not in it or
        there is nothing to play. ``until_gap``: only the steps before the first damaged chunk (lockstep
        nodes cannot step over missing steps: they would wait for them for ever)."""
        reader = BagReader(path)
        topics = list(dict.fromkeys(topics))
        missing = [t for t in topics if t not in reader.topics]
        if missing:
            raise PlaybackError(f"{reader.path}: no topic {', '.join(missing)} (it has "
                                f"{', '.join(sorted(reader.topics)) or 'none'})")
        if CLOCK in topics:
            raise PlaybackError(f"{CLOCK}: not replayed from the bag; the player publishes it itself")
        times: list[int] = []
        groups: list[list[tuple[str, bytes]]] = []
        counts = dict.fromkeys(topics, 0)
        gap = reader.damaged[0].start_ns if until_gap and reader.damaged else None
        dropped: set[int] = set()
        for topic, log_time, data in reader.messages(topics):
            if gap is not None and log_time >= gap:
                dropped.add(log_time)
                continue
            if not times or log_time != times[-1]:
                times.append(log_time)
                groups.append([])
            groups[-1].append((topic, data))
            counts[topic] += 1
        if not times:
            raise PlaybackError(f"{reader.path}: no message on {', '.join(topics)}")
        return cls(times, groups, {t: reader.topics[t][0] for t in topics},
                   {t: reader.topics[t][1] for t in topics}, reader.truncated, counts,
                   reader.completeness.describe(reader.path), len(dropped))

    def describe(self) -> str:
        """What of an incomplete recording is played ('' for a complete one)."""
        if not self.incomplete:
            return ""
        played = f"playing its {len(self)} steps up to t = {self.times[-1] / 1e9:.3f} s"
        if self.dropped:
            played += f" and not the {self.dropped} after the first damaged chunk"
        return f"{self.incomplete}; {played}"

    def __len__(self) -> int:
        return len(self.times)

    def due_by_rate(self, elapsed_wall: float, rate: float) -> int:
        """How many steps are due ``elapsed_wall`` seconds after the start, at ``rate`` x recorded speed."""
        limit = self.times[0] + int(elapsed_wall * rate * 1e9)
        return bisect.bisect_right(self.times, limit)

    def due_by_follow(self, followed_ns: int | None, lead: int) -> int:
        """How many steps may be out when the followed topic's newest stamp is ``followed_ns`` (None:
        nothing yet): the steps up to that stamp and ``lead`` more."""
        reached = 0 if followed_ns is None else bisect.bisect_right(self.times, followed_ns)
        return min(len(self.times), reached + lead)
