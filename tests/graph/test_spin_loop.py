"""The spin loop of every process (ftc_common.process.run) keeps no memory from one turn to the next.

It once called the events executor's spin_until_future_complete 100 times a second, and each call keeps
24 bytes of Python memory for good: the resident set of every loop node grew by ~0.18 MB a minute. Here
an idle node is spun for TURNS turns (counted, not timed) and the Python memory still allocated after
them is compared with that after the first WARM_TURNS."""

from __future__ import annotations

import tracemalloc

from rclpy.node import Node
from rosgraph import domain_id

from ftc_common import process

WARM_TURNS = 200
TURNS = 3200


class TurnCounter(process.Hosted, Node):
    """Counts the loop's turns (its on_spin calls) and measures the Python memory kept between turn
    WARM_TURNS and turn TURNS; then it has finished (exit code 0)."""

    made: list[TurnCounter] = []

    def __init__(self, argv):
        super().__init__("turn_counter")
        self.turns, self.before, self.kept = 0, 0, None
        TurnCounter.made.append(self)

    def on_spin(self) -> None:
        self.turns += 1
        if self.turns == WARM_TURNS:
            tracemalloc.start()
            self.before = tracemalloc.get_traced_memory()[0]
        elif self.turns == TURNS:
            self.kept = tracemalloc.get_traced_memory()[0] - self.before
            tracemalloc.stop()

    def exit_code(self) -> int | None:
        return None if self.kept is None else 0


def test_the_spin_loop_keeps_no_memory_from_turn_to_turn(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id(60, 89)))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setattr(process, "CHECK_PERIOD_S", 0.0)     # a turn per executor call, none waiting
    monkeypatch.setattr(process, "LINGER_S", 0.0)
    TurnCounter.made.clear()
    assert process.run([TurnCounter], ["test_spin_loop"]) == 0
    node = TurnCounter.made[0]
    turns = TURNS - WARM_TURNS
    # 24 bytes a turn before; a few hundred bytes in all is noise (a free list, a cache entry)
    assert node.kept < 2 * turns, f"{node.kept} bytes kept over {turns} turns ({node.kept / turns:.1f} a turn)"
