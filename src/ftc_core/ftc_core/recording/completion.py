"""Whether a recording holds its whole run: the completion mark a writer leaves in a bag, and what a
reader makes of it and of the chunks it could not read.

The mark is the MCAP metadata record ``ftc_ros_completion`` (also copied into the ``custom_data`` of a
bag directory's metadata.yaml), written when the writer closes: why it ended (``finished`` for a run
that ended normally), the steps expected (empty: not known) and recorded, the topic that counts the
steps, the log times of its first and last step, and the messages written on each topic. A file without
the mark (its writer was killed, or its disk filled before the summary) is incomplete by definition; a
mark that says other than the file holds (part of the file removed and the mark kept) makes it
incomplete too, and the reader says which of the mark's figures is wrong (``contradictions``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field

from ftc_core.parameters.safe_yaml import load_bounded

MARK_RECORD = "ftc_ros_completion"
FINISHED = "finished"
NO_MARK = "no completion mark (the writer did not finish: killed, or its disk filled)"


def _dt_of(text: str) -> float | None:
    """The sampling period dt of a parameter file (shared section first; None if not said)."""
    try:
        data = load_bounded(text)
        sections = [data.get("/**", {})] + [v for k, v in data.items() if k != "/**"]
        return next(float(s["ros__parameters"]["dt"]) for s in sections
                    if isinstance(s, dict) and "dt" in s.get("ros__parameters", {}))
    except Exception:  # noqa: BLE001 - a file we cannot read that way says nothing
        return None


def expected_steps(end_ns: int | None, params_text: str) -> int | None:
    """Steps stamped 0, dt, ..., end_ns: how many a recording that meets its end criterion holds."""
    dt = _dt_of(params_text) if params_text else None
    if end_ns is None or not dt or dt <= 0:
        return None
    return round(end_ns / (dt * 1e9)) + 1


class IncompleteRunError(ValueError):
    """A tool was given a recording that does not hold its whole run (the message names it)."""


@dataclass(frozen=True)
class DamagedChunk:
    """A chunk whose data does not match its CRC (or does not decompress): its messages are lost."""
    index: int                 # 1-based, in file order
    chunks: int                # chunks in the file
    problem: str               # "CRC mismatch", "does not decompress", ...
    first_step: int | None     # 1-based ordinals of the lost steps on the step topic (None: none lost)
    last_step: int | None
    start_ns: int              # log times the chunk covers
    end_ns: int
    messages: int              # messages lost (-1: unknown)

    def describe(self, path) -> str:
        steps = ((f"{self.messages:,} messages lost" if self.messages > 0 else "its steps unknown")
                 if self.first_step is None else
                 f"step {self.first_step:,} lost" if self.first_step == self.last_step else
                 f"steps {self.first_step:,}-{self.last_step:,} lost")
        return (f"chunk {self.index} of {self.chunks} of {path} is damaged ({self.problem}): {steps} "
                f"(t = {self.start_ns / 1e9:.3f}-{self.end_ns / 1e9:.3f} s)")


@dataclass
class Completeness:
    """What a reader knows of a recording's completeness (``BagReader.completeness``)."""
    marked: bool                         # the writer left its mark
    ended: str                           # FINISHED, or why it stopped
    expected: int | None                 # steps the run was to have (None: not known)
    recorded: int | None                 # steps written (the mark), or readable (no mark)
    first_ns: int | None                 # log time of the first and the last step
    last_ns: int | None
    step_topic: str = ""
    damaged: list[DamagedChunk] = field(default_factory=list)
    topic_counts: dict[str, int] | None = None       # messages per topic, as the mark says (None: not said)
    contradictions: list[str] = field(default_factory=list)   # where the mark and the file disagree

    @property
    def complete(self) -> bool:
        short = self.expected is not None and (self.recorded or 0) < self.expected
        return (self.marked and self.ended == FINISHED and not short and not self.damaged
                and not self.contradictions)

    def check_against(self, steps: int | None, first_ns: int | None, last_ns: int | None,
                      counts: Mapping[str, int]) -> None:
        """Compare the mark with what the file holds (its steps on the step topic, their first and last
        log time, the messages per topic); each disagreement goes into ``contradictions``, and the
        file's figures replace the mark's, so that describe() says what there is."""
        found = []
        if steps is not None and self.recorded is not None and steps != self.recorded:
            found.append(f"steps: the mark says {self.recorded:,}, the file holds {steps:,}")
        # the file may not span less than the mark says (the mark's ends are the first and last written)
        if steps and self.first_ns is not None and self.last_ns is not None and (
                first_ns > self.first_ns or last_ns < self.last_ns):
            found.append(f"range: the mark says t = {self.first_ns / 1e9:.3f}-{self.last_ns / 1e9:.3f} s, the file "
                         f"holds t = {first_ns / 1e9:.3f}-{last_ns / 1e9:.3f} s")
        for topic in sorted(set(self.topic_counts or {}) | (set(counts) if self.topic_counts is not None else set())):
            said, held = (self.topic_counts or {}).get(topic, 0), counts.get(topic, 0)
            if said != held:
                found.append(f"{topic}: the mark says {said:,} messages, the file holds {held:,}")
        self.contradictions = [*self.contradictions, *found]
        if found:
            self.recorded, self.first_ns, self.last_ns = steps, first_ns, last_ns

    @property
    def steps_lost(self) -> int:
        return sum(d.last_step - d.first_step + 1 for d in self.damaged if d.first_step is not None)

    def describe(self, path) -> str:
        """One line: what the recording holds and why it is incomplete ('' when complete)."""
        if self.complete:
            return ""
        why = []
        if not self.marked:
            why.append(NO_MARK)
        elif self.ended != FINISHED:
            why.append(f"the run ended: {self.ended}")
        readable = max((self.recorded or 0) - self.steps_lost, 0)
        holds = f"{readable:,}" + (f" of {self.expected:,}" if self.expected is not None else "") + " steps"
        if readable and self.first_ns is not None and self.last_ns is not None:
            holds += f" (t = {self.first_ns / 1e9:.3f}-{self.last_ns / 1e9:.3f} s)"
        why += [d.describe(path) for d in self.damaged]
        if self.contradictions:
            why.append(f"its completion mark does not match the file ({'; '.join(self.contradictions)})")
        return f"{path}: incomplete run, {holds}; {'; '.join(why) or 'fewer steps than expected'}"

    def to_metadata(self) -> dict[str, str]:
        def text(v):
            return "" if v is None else str(v)
        return {"ended": self.ended, "steps_expected": text(self.expected), "steps_recorded": text(self.recorded),
                "step_topic": self.step_topic, "first_step_ns": text(self.first_ns),
                "last_step_ns": text(self.last_ns),
                **({"topic_counts": json.dumps(dict(sorted(self.topic_counts.items())))}
                   if self.topic_counts is not None else {})}

    @classmethod
    def from_metadata(cls, record: Mapping[str, str] | None) -> Completeness:
        """The mark as written (a missing record: unmarked, nothing known)."""
        if not record:
            return cls(marked=False, ended=NO_MARK, expected=None, recorded=None, first_ns=None, last_ns=None)

        def number(key):
            try:
                return int(record.get(key, ""))
            except ValueError:
                return None
        counts, unreadable = None, []
        if record.get("topic_counts"):
            try:
                counts = {str(k): int(v) for k, v in json.loads(record["topic_counts"]).items()}
            except (ValueError, TypeError, AttributeError):
                unreadable = ["topic_counts: not a mapping of topics to counts"]
        return cls(marked=True, ended=record.get("ended", "") or "not said", expected=number("steps_expected"),
                   recorded=number("steps_recorded"), first_ns=number("first_step_ns"),
                   last_ns=number("last_step_ns"), step_topic=record.get("step_topic", ""),
                   topic_counts=counts, contradictions=unreadable)

