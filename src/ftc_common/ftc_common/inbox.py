"""Matching a node's inputs by step stamp (lockstep), never by arrival order."""

from __future__ import annotations

from .node import LOOKAHEAD, Rejected  # noqa: F401 - LOOKAHEAD: how far ahead an input may be


class StepInbox:
    """Holds the inputs of each step k until every required one is there.

    `put` rejects an input for a step already processed (old or duplicate), one too far in the
    future, and a second copy of an input still waiting; `ready` yields each step's inputs once
    all have arrived.
    """

    def __init__(self, required: tuple[str, ...]):
        self.required = required
        self.next = 0                         # the step the node waits for
        self.pending: dict[int, dict[str, object]] = {}

    def put(self, name: str, k: int, value) -> None:
        if k < self.next:
            raise Rejected("old", f"{name} for step {k}, already past step {self.next - 1}")
        if k >= self.next + LOOKAHEAD:
            raise Rejected("future", f"{name} for step {k} while waiting for step {self.next}")
        slot = self.pending.setdefault(k, {})
        if name in slot:
            raise Rejected("duplicate", f"second {name} for step {k}")
        slot[name] = value

    def ready(self):
        """Yield (k, inputs) for each step whose inputs are complete, in step order."""
        while True:
            slot = self.pending.get(self.next)
            if slot is None or len(slot) < len(self.required):
                return
            del self.pending[self.next]
            self.next += 1
            yield self.next - 1, slot
