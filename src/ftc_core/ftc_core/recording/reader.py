"""Reading rosbag2 MCAP recordings (see ftc_core.recording.bag_writer), also unfinished or damaged ones, and
saying so (:attr:`BagReader.completeness`)."""

from __future__ import annotations

import io
import os
import struct
import warnings
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from ftc_core.graph.cdr import deserialize_joint_state
from ftc_core.graph.qos import QosProfile
from ftc_core.graph.topics import CLOCK, PLANT_STATE
from ftc_core.recording.chunks import chunk_counts, chunk_problems, chunked_messages, ordered_messages
from ftc_core.recording.completion import MARK_RECORD, Completeness, DamagedChunk, IncompleteRunError
from ftc_core.recording.offered_qos import parse_offered_qos


class TopicNotFoundError(KeyError):
    """A requested topic is not in the recording."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class _Bounded(io.RawIOBase):
    """The first ``limit`` bytes of a binary file (the complete records of a truncated MCAP)."""

    def __init__(self, f: Any, limit: int):
        self._f, self._left = f, limit

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        n = min(len(b), self._left)
        data = self._f.read(n)
        b[:len(data)] = data
        self._left -= len(data)
        return len(data)


_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _complete_prefix(f: Any, size: int) -> int:
    """Offset just after the last record whose declared length fits in the file."""
    pos = 8
    while pos + 9 <= size:
        f.seek(pos)
        _, length = struct.unpack("<BQ", f.read(9))
        if pos + 9 + length > size:
            break
        pos += 9 + length
    return pos


class BagReader:
    """Read a recording written by :class:`BagWriter` or by ``ros2 bag record -s mcap``.

    ``path``: a bag directory (its single .mcap file, from metadata.yaml if present) or a .mcap
    file. A finished file is read through its summary; an unfinished one (no footer, e.g. the
    recorder was SIGKILLed) is read record by record up to the last complete chunk, with
    ``truncated = True`` and one warning. A chunk whose data does not match its CRC is left out
    (never read as whole) and listed in ``damaged`` with the steps it held, with one warning, when
    the chunks are first read (or ``damaged``, ``counts`` or :attr:`completeness` first asked for);
    :attr:`completeness` says whether the file holds its whole run.

    ``topics``: {topic: (type_name, [QosProfile])}; ``metadata``: {record name: {key: value}};
    ``counts``: {topic: number of messages readable (a damaged chunk's are not counted)}.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = self._mcap_file(Path(path))
        self.topics: dict[str, tuple[str, list[QosProfile]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self._counts: dict[str, int] = {}
        self.truncated = False
        self._damaged: list[DamagedChunk] = []
        self._problems: dict[int, str] | None = None   # damaged chunks by position (None: not checked yet)
        self._completeness: Completeness | None = None
        self._recovered: list[tuple[int, str, bytes]] | None = None
        self._summary: Any = None
        with open(self.path, "rb") as f:
            summary = None
            try:
                summary = make_reader(f).get_summary()
            except (McapError, struct.error, EOFError, OSError, ValueError):
                pass  # no valid footer: unfinished
            if summary is not None:
                self._read_summary(f, summary)
            else:
                self._recover(f)

    @staticmethod
    def _mcap_file(path: Path) -> Path:
        if not path.is_dir():
            if not path.exists():
                raise FileNotFoundError(f"no recording at {path}")
            return path
        meta = path / "metadata.yaml"
        files: list[Path] = []
        if meta.exists():
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            files = [path / Path(p).name for p in info.get("relative_file_paths", [])]
        if not files:
            files = sorted(path.glob("*.mcap"))
        if len(files) != 1:
            raise ValueError(f"{path}: expected one .mcap file, found {[str(p) for p in files]}")
        return files[0]

    def _add_channel(self, channel: Channel, schemas: Mapping[int, Schema]) -> None:
        schema = schemas.get(channel.schema_id)
        qos = parse_offered_qos(channel.metadata.get("offered_qos_profiles", ""))
        self.topics[channel.topic] = (schema.name if schema else "", qos)
        self._counts.setdefault(channel.topic, 0)

    def _read_summary(self, f: Any, summary: Any) -> None:
        self._summary = summary
        for channel in summary.channels.values():
            self._add_channel(channel, summary.schemas)
        if summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                self._counts[summary.channels[cid].topic] = n
        f.seek(0)
        for record in make_reader(f).iter_metadata():
            self.metadata[record.name] = dict(record.metadata)
        if not summary.chunk_indexes:
            self._problems = {}

    @property
    def counts(self) -> dict[str, int]:
        self._check_chunks()
        return self._counts

    @property
    def damaged(self) -> list[DamagedChunk]:
        self._check_chunks()
        return self._damaged

    @property
    def _skip(self) -> frozenset[int]:
        return frozenset(self._problems or ())

    def step_topic(self) -> str | None:
        """The topic with one message per step: the mark's, else the plant state or /clock."""
        named = (self.metadata.get(MARK_RECORD) or self.metadata.get("ftc_ros", {})).get("step_topic", "")
        return next((t for t in (named, PLANT_STATE, CLOCK) if t and t in self.topics), None)

    def _check_chunks(self) -> None:
        """Every chunk against its CRC, once (unless a read of every chunk has done it)."""
        if self._problems is None:
            with open(self.path, "rb") as f:
                problems = chunk_problems(f, self._summary)
            self._note_problems(problems)

    def _note_problems(self, problems: dict[int, str]) -> None:
        """The damaged chunks: numbered with the steps they held, taken off the counts, warned about."""
        self._problems = problems
        if not problems:
            return
        summary = self._summary
        step_topic = self.step_topic()
        step_ids = {cid for cid, ch in summary.channels.items() if ch.topic == step_topic}
        steps_before = 0
        with open(self.path, "rb") as f:
            per_chunk = chunk_counts(f, summary)
        for i, (index, counts) in enumerate(zip(summary.chunk_indexes, per_chunk)):
            steps = sum(counts.get(cid, 0) for cid in step_ids) if counts is not None else None
            if i in problems:
                for cid, n in (counts or {}).items():
                    topic = summary.channels[cid].topic
                    self._counts[topic] = max(self._counts[topic] - n, 0)
                self._damaged.append(DamagedChunk(
                    index=i + 1, chunks=len(summary.chunk_indexes), problem=problems[i],
                    first_step=steps_before + 1 if steps else None, last_step=steps_before + steps if steps else None,
                    start_ns=index.message_start_time, end_ns=index.message_end_time,
                    messages=sum(counts.values()) if counts is not None else -1))
            steps_before += steps or 0
        warnings.warn("; ".join(d.describe(self.path) for d in self._damaged), stacklevel=4)

    @property
    def completeness(self) -> Completeness:
        """Whether the file holds its whole run: the writer's mark (none in an unfinished file), the
        steps it has and the damaged chunks (:mod:`ftc_core.recording.completion`)."""
        if self._completeness is None:
            mark = None if self.truncated else self.metadata.get(MARK_RECORD)
            found = Completeness.from_metadata(mark)
            if not found.marked:              # said at the start of the file
                found.expected = Completeness.from_metadata(self.metadata.get("ftc_ros")).expected
            topic = self.step_topic()
            if (not found.marked or found.recorded is None) and topic is not None:
                times = self.topic_messages([topic])[topic][0]   # what there is to read
                found.recorded = int(times.size)
                found.first_ns, found.last_ns = (int(times[0]), int(times[-1])) if times.size else (None, None)
                found.step_topic = topic
            found.damaged = list(self.damaged)
            self._completeness = found
        return self._completeness

    def check_complete(self, allow_incomplete: bool = True) -> str:
        """'' for a complete recording; else its one line (:meth:`Completeness.describe`), raised as
        :class:`IncompleteRunError` or, with ``allow_incomplete``, warned and returned."""
        line = self.completeness.describe(self.path)
        if line and not allow_incomplete:
            raise IncompleteRunError(line)
        if line:
            warnings.warn(line, stacklevel=3)
        return line

    def _recover(self, f: Any) -> None:
        """Stream the complete records of an unfinished file; keep the messages of whole chunks."""
        size = os.fstat(f.fileno()).st_size
        f.seek(0)
        if f.read(8) != _MCAP_MAGIC:
            raise ValueError(f"{self.path} is not an MCAP file")
        end = _complete_prefix(f, size)
        f.seek(0)
        got = _Recovery(self)
        try:
            for record in StreamReader(_Bounded(f, end), emit_chunks=True).records:
                if not got.feed(record):
                    break
        except Exception:  # noqa: BLE001 - anything after the last good record is garbage
            pass
        got.messages.sort(key=lambda m: m[0])  # stable: file order among equal log times
        self._recovered = got.messages
        self.truncated = not got.finished
        self._damaged, self._problems = got.damaged(), {}
        if self._damaged:
            warnings.warn("; ".join(d.describe(self.path) for d in self._damaged), stacklevel=3)
        if got.finished:  # complete, merely without a summary section
            return
        warnings.warn(f"{self.path}: unfinished MCAP file (no summary/footer); recovered "
                      f"{len(got.messages)} messages from {got.chunks - len(self._damaged)} complete chunks",
                      stacklevel=3)

    def check_topics(self, topics: Iterable[str] | str | None) -> list[str] | None:
        """The topics as a list; :class:`TopicNotFoundError` (one line) for the first one not recorded."""
        if topics is None:
            return None
        topics = [topics] if isinstance(topics, str) else list(topics)
        for t in topics:
            if t not in self.topics:
                raise TopicNotFoundError(f"topic {t!r} is not in {self.path} "
                                         f"(topics: {', '.join(sorted(self.topics)) or 'none'})")
        return topics

    def messages(self, topics: Iterable[str] | str | None = None
                 ) -> Iterator[tuple[str, int, bytes]]:
        """``(topic, log_time_ns, cdr_bytes)`` in log-time order (ties in file order)."""
        wanted = self.check_topics(topics)
        if self._recovered is not None:
            keep = None if wanted is None else set(wanted)
            for log_time, topic, data in self._recovered:
                if keep is None or topic in keep:
                    yield topic, log_time, data
            return
        self._check_chunks()
        if self._skip:                      # the generic reader would read the damaged chunks too
            with open(self.path, "rb") as f:
                for log_time, topic, data in ordered_messages(f, self._summary, wanted, self._skip):
                    yield topic, log_time, data
            return
        with open(self.path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=wanted,
                                                                    log_time_order=True):
                yield channel.topic, message.log_time, message.data

    def topic_messages(self, topics: Iterable[str] | str) -> dict[str, tuple[np.ndarray, list[bytes]]]:
        """Per topic ``(log_time_ns (N,) int64, [cdr_bytes])``: what :meth:`messages` yields, grouped by
        topic. A finished file is read straight from its chunks (:mod:`ftc_core.recording.chunks`), several
        times faster than :meth:`messages`."""
        wanted = self.check_topics(topics)
        found = problems = None
        if self._summary is not None and self._summary.chunk_indexes:
            try:
                with open(self.path, "rb") as f:
                    found, problems = chunked_messages(f, self._summary, wanted, self._skip)
            except Exception:  # noqa: BLE001 - anything unusual: the generic reader decides
                found = None
        if problems is not None and self._problems is None:   # every chunk was read: checked on the way
            self._note_problems(problems)
        if found is None:
            lists: dict[str, tuple[list[int], list[bytes]]] = {topic: ([], []) for topic in wanted}
            for topic, log_time, data in self.messages(wanted):
                lists[topic][0].append(log_time)
                lists[topic][1].append(data)
            found = {topic: (np.array(times, np.int64), datas) for topic, (times, datas) in lists.items()}
        out = {}
        for topic, (log_times, datas) in found.items():
            if (np.diff(log_times) < 0).any():     # as messages(): log-time order, ties in file order
                order = np.argsort(log_times, kind="stable")
                log_times, datas = log_times[order], [datas[i] for i in order]
            out[topic] = (log_times, datas)
        return out

    def joint_states(self, topic: str, *, clock: str = "stamp"
                     ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray, np.ndarray]:
        """All messages of a sensor_msgs/msg/JointState topic as arrays:
        ``(t_ns (N,) int64, names, position (N, m), velocity (N, m_v), effort (N, m_e))``.
        ``clock``: 'stamp' (header.stamp) or 'log' (log time). The names must not change; each
        array must have the same length in every message, or be empty in some (rows of NaN)."""
        self.check_topics([topic])
        type_name = self.topics[topic][0]
        if type_name != "sensor_msgs/msg/JointState":
            raise ValueError(f"topic {topic!r} in {self.path} is {type_name}, not JointState")
        if clock not in ("stamp", "log"):
            raise ValueError(f"clock={clock!r}: expected 'stamp' or 'log'")
        ts: list[int] = []
        cols: list[list[np.ndarray]] = [[], [], []]
        names: list[str] | None = None
        for _, log_time, data in self.messages([topic]):
            stamp, _, n, *arrays = deserialize_joint_state(data)
            if names is None:
                names = n
            elif n != names:
                raise ValueError(f"{self.path}: joint names on {topic!r} change at t={log_time} ns")
            ts.append(stamp if clock == "stamp" else log_time)
            for col, a in zip(cols, arrays):
                col.append(a)
        out = []
        for label, col in zip(("position", "velocity", "effort"), cols):
            width = max((a.size for a in col), default=0)
            m = np.full((len(col), width), np.nan)
            for i, a in enumerate(col):
                if a.size == width:
                    m[i] = a
                elif a.size:
                    raise ValueError(f"{self.path}: {topic!r} {label} has {a.size} entries in "
                                     f"message {i}, {width} elsewhere")
            out.append(m)
        return np.asarray(ts, dtype=np.int64), names or [], out[0], out[1], out[2]

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        pass


class _Recovery:
    """What a record-by-record read of an unfinished file keeps: the messages of whole chunks, and the
    damaged chunks with the steps they held (counted on the plant state, else /clock: no mark names the
    step topic before the end of such a file)."""

    def __init__(self, reader: BagReader):
        self.reader = reader
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.messages: list[tuple[int, str, bytes]] = []
        self.chunks = 0
        self.finished = False
        self.lost: list[list] = []      # [chunk number, problem, start, end, steps before it, steps in it]

    def step_topic(self) -> str:
        return PLANT_STATE if PLANT_STATE in self.reader.topics else CLOCK

    def feed(self, record: Any) -> bool:
        """Take one record; False: stop reading (the footer, or a record that makes no sense)."""
        if isinstance(record, Chunk):
            return self.chunk(record)
        if isinstance(record, MessageIndex):
            channel = self.channels.get(record.channel_id)
            if self.lost and self.lost[-1][0] == self.chunks and channel is not None \
                    and channel.topic == self.step_topic():
                self.lost[-1][5] = len(record.records)        # the damaged chunk's steps
        elif isinstance(record, Metadata):
            self.reader.metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Footer):
            self.finished = True
            return False
        else:
            return self.take(record)
        return True

    def chunk(self, record: Chunk) -> bool:
        self.chunks += 1
        try:
            inner = breakup_chunk(record, validate_crc=True)
        except Exception as exc:  # noqa: BLE001 - its records are lost, the next ones may be whole
            problem = "CRC mismatch" if "crc" in str(exc).lower() else "does not decompress"
            self.lost.append([self.chunks, problem, record.message_start_time, record.message_end_time,
                              self.reader._counts.get(self.step_topic(), 0), 0])
            return True
        return all(self.take(r) for r in inner)

    def take(self, record: Any) -> bool:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
            self.reader._add_channel(record, self.schemas)
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                return False
            self.messages.append((record.log_time, channel.topic, record.data))
            self.reader._counts[channel.topic] += 1
        return True

    def damaged(self) -> list[DamagedChunk]:
        return [DamagedChunk(index=n, chunks=self.chunks, problem=problem, first_step=before + 1 if count else None,
                             last_step=before + count if count else None, start_ns=start, end_ns=end, messages=-1)
                for n, problem, start, end, before, count in self.lost]
