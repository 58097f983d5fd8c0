"""rosbag2-compatible MCAP recordings, written and read without ROS (no rclpy import).

A recording is either a rosbag2 *bag directory* (``BagWriter('run1')`` writes ``run1/run1_0.mcap``
and, on close, ``run1/metadata.yaml``; this is what ``ros2 bag record`` produces and what
``rosbags`` needs) or a single ``*.mcap`` file (``BagWriter('run1.mcap')``; enough for
``ros2 bag info/play <file>``, Foxglove and ``mcap_ros2.reader``).

The file follows rosbag2_storage_mcap (Jazzy): header profile ``ros2``; one schema per type,
encoding ``ros2msg``, named ``pkg/msg/Type``, whose data is the concatenated .msg definition
(see :mod:`ftc_core.recording.msgdefs`); channels with ``message_encoding: cdr`` and the metadata
``offered_qos_profiles`` (YAML as rosbag2 writes it) and ``topic_type_hash``; log/publish time in
ns; a ``rosbag2`` metadata record with ``serialized_metadata`` (the bag metadata, version 9), our
own ``ftc_ros`` metadata record, zstd chunks (each with its uncompressed CRC), statistics,
chunk/message/metadata indexes, and on close the completion mark of
:mod:`ftc_core.recording.completion` (``ftc_ros_completion``: how the run ended, steps expected and
recorded on ``step_topic``).

The records are laid out as mcap's own writer lays them out (:mod:`ftc_core.recording.mcap_stream`,
which also takes a block of steps at once: :meth:`BagWriter.write_steps`).

Crash safety: the writer keeps the open chunk in memory and writes it (compressed, followed
by its message indexes) when it exceeds ``chunk_size`` bytes or on :meth:`BagWriter.flush`. We give
it an unbuffered file, so every finished chunk is in the OS as soon as it is written, and we also
finish the open chunk after ``flush_interval`` seconds of wall time; a SIGKILL therefore loses at
most the last ``min(chunk_size worth, flush_interval)`` of data. :class:`BagReader` reads such an
unfinished file record by record up to the last complete chunk.
"""

from __future__ import annotations

import contextlib
import functools
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml
from mcap.writer import __version__ as _MCAP_VERSION

from ftc_core.graph.qos import QosProfile
from ftc_core.recording.aside import partial_path, publish, refuse_existing
from ftc_core.recording.codec import full_type
from ftc_core.recording.completion import FINISHED, MARK_RECORD, Completeness
from ftc_core.recording.mcap_stream import McapStream
from ftc_core.recording.msgdefs import message_definition, type_hash
from ftc_core.recording.offered_qos import offered_qos_yaml

try:
    from ftc_core import __version__ as _FTC_VERSION
except ImportError:  # package init not there (yet)
    _FTC_VERSION = "0.0.0+unknown"

__all__ = ["BagWriter", "WriterStats", "LIBRARY", "ROSBAG2_METADATA_VERSION", "ctrl_c_between_steps"]

LIBRARY = f"ftc_ros/{_FTC_VERSION} (records of mcap-python/{_MCAP_VERSION})"
ROSBAG2_METADATA_VERSION = 9  # Jazzy: QoS policies as strings


@contextlib.contextmanager
def ctrl_c_between_steps():
    """``with ctrl_c_between_steps() as step_done: ... step_done() after each step``: a Ctrl-C while a bag
    is written takes effect at the next ``step_done()``, not in the middle of one of the mcap writer's
    records, so that the writer still closes a consistent file, marked as interrupted, holding every step
    it counted. Only where Python's own SIGINT handler is in force (a tool's main thread)."""
    pending: list[int] = []

    def step_done() -> None:
        if pending:
            pending.clear()
            raise KeyboardInterrupt

    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield lambda: None
        return
    previous = signal.signal(signal.SIGINT, lambda signum, _frame: pending.append(signum))
    try:
        yield step_done
    finally:
        signal.signal(signal.SIGINT, previous)
    step_done()                     # one that came while the file was being closed: now


class _RawFile:
    """Unbuffered write-only file for the mcap writer: each write goes straight to the OS, so
    whatever the writer has handed over survives a SIGKILL of this process (not a power cut:
    use :meth:`BagWriter.flush` with ``fsync=True`` for that)."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view.nbytes:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class WriterStats:
    """Counters of a :class:`BagWriter`. ``out_of_order``: messages whose log time is earlier
    than the previous one on the same topic (accepted, readers sort by log time)."""

    messages: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    out_of_order: dict[str, int] = field(default_factory=dict)
    first_log_time: int | None = None
    last_log_time: int | None = None
    bytes_written: int = 0


# libyaml's emitter when there (a run's bag is written in a fraction of a second: the pure Python one took
# a fifth of it); its parse of the few QoS texts once
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


@functools.lru_cache(maxsize=64)
def _parsed(text: str):
    return yaml.safe_load(text)


_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": "", "": "", None: ""}


@dataclass
class _Topic:
    channel_id: int
    type_name: str
    qos: list[QosProfile]
    type_hash: str
    sequence: int = 0
    last_log_time: int | None = None


class BagWriter:
    """Write a rosbag2-compatible MCAP recording (see the module doc for the layout).

    ``path``: a bag directory (created; must not exist or be empty) or a ``*.mcap`` file.
    ``metadata``: ``{record name: {key: value}}`` written at the start as MCAP metadata records;
    an ``ftc_ros`` record with the software version is always written (keys given under
    ``ftc_ros`` are added to it, e.g. ``{'ftc_ros': {'params_file': text}}``).
    ``chunk_size`` (uncompressed bytes) and ``flush_interval`` (s of wall time) bound what a crash
    can lose: the ftc_ros topics at 1 kHz (clock + five JointState) produce ~0.9 MB/s, so the
    default 512 KiB chunk holds ~0.6 s of simulated time (lockstep may run faster than real time;
    ``flush_interval`` bounds the wall time). Thread-safe. Use as a context manager or call
    :meth:`close` (a recorder should turn SIGINT/SIGTERM into an exception or a flag that leads to
    :meth:`close`; never call it from a signal handler while another write may be running).
    ``step_topic``: the topic with one message per step (its count and first/last log time go into the
    completion mark); ``expected_steps``: how many the run is to have (None: not known).
    ``aside``: write under ``<stem>.partial<suffix>`` (:mod:`ftc_core.recording.aside`) and rename to
    ``path`` only on a close that says the run finished; an existing ``path`` is refused at once.
    ``zstd_level``: 3 as mcap's own writer.
    """

    def __init__(self, path: str | os.PathLike, *, compression: str | None = "zstd",
                 chunk_size: int = 1 << 19, metadata: Mapping[str, Mapping[str, str]] | None = None,
                 flush_interval: float | None = 1.0, step_topic: str | None = None,
                 expected_steps: int | None = None, aside: bool = False, zstd_level: int = 3):
        path = Path(path)
        if compression not in _COMPRESSION:
            raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or 'none'")
        self._final: Path | None = None
        if aside:
            refuse_existing(path)
            self._final, path = path, partial_path(path)
        if path.suffix == ".mcap":
            self.bag_dir: Path | None = None
            self.mcap_path = path
        else:
            if path.exists() and (not path.is_dir() or any(path.iterdir())):
                raise FileExistsError(f"bag directory {path} exists and is not empty")
            path.mkdir(parents=True, exist_ok=True)
            self.bag_dir = path
            name = (self._final or path).name         # the file keeps its final name inside the directory
            self.mcap_path = path / f"{name}_0.mcap"
        self.compression = "" if compression in (None, "", "none") else compression
        self.stats = WriterStats()
        self._flush_interval = flush_interval
        self.step_topic, self.expected_steps = step_topic, expected_steps
        self._first_step_ns: int | None = None
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._closed = False
        self._sink = _RawFile(self.mcap_path)
        self._writer = McapStream(self._sink, chunk_size=chunk_size, compression=_COMPRESSION[compression],
                                  zstd_level=zstd_level)
        self._writer.start(profile="ros2", library=LIBRARY)
        records = {k: dict(v) for k, v in (metadata or {}).items()}
        if "rosbag2" in records or MARK_RECORD in records:
            raise ValueError(f"metadata record names 'rosbag2' and {MARK_RECORD!r} are reserved (written on close)")
        # what the run is to hold, said at the start too: a file whose writer was killed still tells
        expected = {"steps_expected": str(expected_steps)} if expected_steps is not None else {}
        records["ftc_ros"] = {"version": _FTC_VERSION, "writer": LIBRARY, **expected,
                              **({"step_topic": step_topic} if step_topic else {}), **records.get("ftc_ros", {})}
        for name in ["ftc_ros", *(k for k in records if k != "ftc_ros")]:
            self.add_metadata(name, records[name])
        self._mark = (self._sink.tell(), time.monotonic())

    # -- topics and messages

    def add_topic(self, topic: str, type_name: str,
                  qos_profiles: Sequence[QosProfile] | QosProfile = (QosProfile(),)) -> None:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``) with the QoS
        profiles its publishers offer. Registering the same topic and type again is a no-op."""
        full = full_type(type_name)
        qos = [qos_profiles] if isinstance(qos_profiles, QosProfile) else list(qos_profiles)
        with self._lock:
            self._check_open()
            known = self._topics.get(topic)
            if known is not None:
                if known.type_name != full:
                    raise ValueError(f"topic {topic!r} already added with type {known.type_name}, "
                                     f"not {full}")
                return
            schema_id = self._schemas.get(full)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=full, encoding="ros2msg", data=message_definition(full).encode("utf-8"))
                self._schemas[full] = schema_id
            thash = type_hash(full)
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=schema_id,
                metadata={"offered_qos_profiles": offered_qos_yaml(qos), "topic_type_hash": thash})
            self._topics[topic] = _Topic(channel_id, full, qos, thash)
            self.stats.per_topic[topic] = 0
            self.stats.out_of_order[topic] = 0

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message. ValueError for a topic not added."""
        t = self._topics.get(topic)
        if t is None:
            raise ValueError(f"topic {topic!r} was not added to {self.mcap_path} (add_topic first)")
        log_time_ns = int(log_time_ns)
        with self._lock:
            self._check_open()
            t.sequence += 1
            self._writer.add_message(
                channel_id=t.channel_id, log_time=log_time_ns, data=data,
                publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
                sequence=t.sequence)
            s = self.stats
            s.messages += 1
            s.per_topic[topic] += 1
            if t.last_log_time is not None and log_time_ns < t.last_log_time:
                s.out_of_order[topic] += 1
            t.last_log_time = log_time_ns
            if topic == self.step_topic and self._first_step_ns is None:
                self._first_step_ns = log_time_ns
            s.first_log_time = log_time_ns if s.first_log_time is None else min(s.first_log_time,
                                                                               log_time_ns)
            s.last_log_time = log_time_ns if s.last_log_time is None else max(s.last_log_time,
                                                                             log_time_ns)
            s.bytes_written = self._sink.tell()
            self._keep_flushed()

    def write_steps(self, topics: Sequence[str], payloads: Sequence[np.ndarray], log_times_ns) -> None:
        """K steps at once: at step k one message on each of ``topics`` in turn, its CDR row k of that
        topic's ``payloads`` array (uint8, K x its length), log and publish time ``log_times_ns[k]``. The file
        is the same as from :meth:`write` message by message, step by step (a simulated run's bag)."""
        stamps = np.asarray(log_times_ns, np.int64)
        K, n = stamps.size, len(topics)
        entries = [self._topics.get(topic) for topic in topics]
        missing = [topic for topic, t in zip(topics, entries) if t is None]
        if missing:
            raise ValueError(f"topic {missing[0]!r} was not added to {self.mcap_path} (add_topic first)")
        if K == 0:
            return
        with self._lock:
            self._check_open()
            self._writer.add_steps([t.channel_id for t in entries], [t.sequence + 1 for t in entries], payloads,
                                   stamps)
            s = self.stats
            backwards = int((np.diff(stamps) < 0).sum())
            for topic, t in zip(topics, entries):
                t.sequence += K
                s.per_topic[topic] += K
                s.out_of_order[topic] += backwards + int(t.last_log_time is not None and stamps[0] < t.last_log_time)
                t.last_log_time = int(stamps[-1])
            if self.step_topic in topics and self._first_step_ns is None:
                self._first_step_ns = int(stamps[0])
            s.messages += K * n
            first, last = int(stamps.min()), int(stamps.max())
            s.first_log_time = first if s.first_log_time is None else min(s.first_log_time, first)
            s.last_log_time = last if s.last_log_time is None else max(s.last_log_time, last)
            s.bytes_written = self._sink.tell()
            self._keep_flushed()

    def _keep_flushed(self) -> None:
        """Finish the open chunk when it has been open for flush_interval seconds."""
        if self._flush_interval is not None:
            pos, since = self._mark
            now = time.monotonic()
            if self._sink.tell() != pos:  # the writer finished a chunk by size
                self._mark = (self._sink.tell(), now)
            elif now - since >= self._flush_interval:
                self.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (written to the file at once, outside chunks)."""
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def flush(self, fsync: bool = False) -> None:
        """Finish the open chunk and hand it to the OS (``fsync``: also to the disk)."""
        with self._lock:
            self._check_open()
            self._writer.flush()
            if fsync:
                self._sink.fsync()
            self._mark = (self._sink.tell(), time.monotonic())
            self.stats.bytes_written = self._sink.tell()

    # -- finishing

    def bag_metadata(self) -> dict[str, Any]:
        """The rosbag2 BagMetadata (version 9) of what has been written so far, as a dict."""
        s = self.stats
        start = s.first_log_time or 0
        duration = (s.last_log_time - s.first_log_time) if s.messages else 0
        fname = self.mcap_path.name
        topics = [{"topic_metadata": {
            "name": name, "type": t.type_name, "serialization_format": "cdr",
            "offered_qos_profiles": _parsed(offered_qos_yaml(t.qos)),
            "type_description_hash": t.type_hash},
            "message_count": s.per_topic[name]} for name, t in self._topics.items()]
        return {
            "version": ROSBAG2_METADATA_VERSION, "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": s.messages, "topics_with_message_count": topics,
            "compression_format": "", "compression_mode": "",
            "relative_file_paths": [fname],
            "files": [{"path": fname, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": s.messages}],
            "custom_data": {}, "ros_distro": os.environ.get("ROS_DISTRO") or "jazzy",
        }

    def completeness(self, ended: str = FINISHED) -> Completeness:
        """The completion mark of what has been written so far, the run having ended as ``ended``."""
        topic = self._topics.get(self.step_topic or "")
        recorded = self.stats.per_topic.get(self.step_topic) if topic is not None else None
        return Completeness(marked=True, ended=ended, expected=self.expected_steps, recorded=recorded,
                            first_ns=self._first_step_ns, last_ns=topic.last_log_time if topic else None,
                            step_topic=self.step_topic or "")

    def close(self, ended: str = FINISHED) -> None:
        """Write the completion mark (the run ended as ``ended``: FINISHED when normally), the
        ``rosbag2`` metadata record, the summary (statistics, indexes) and the footer; in directory
        mode also ``metadata.yaml``. Idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                mark = self.completeness(ended).to_metadata()
                self._writer.add_metadata(MARK_RECORD, mark)
                meta = self.bag_metadata()
                meta["custom_data"] = {f"{MARK_RECORD}.{k}": v for k, v in mark.items()}
                self._writer.add_metadata(
                    "rosbag2", {"serialized_metadata": yaml.dump(meta, Dumper=_DUMPER, sort_keys=False)})
                self._writer.finish()
                self.stats.bytes_written = self._sink.tell()
            finally:
                self._closed = True
                self._sink.close()
            if self.bag_dir is not None:
                text = yaml.dump({"rosbag2_bagfile_information": meta}, Dumper=_DUMPER, sort_keys=False)
                (self.bag_dir / "metadata.yaml").write_text(text, encoding="utf-8")
            if self._final is not None and ended == FINISHED:
                self._publish()

    def _publish(self) -> None:
        """The finished aside under its final name."""
        written = self.bag_dir if self.bag_dir is not None else self.mcap_path
        publish(written, self._final)
        if self.bag_dir is not None:
            self.bag_dir, self.mcap_path = self._final, self._final / self.mcap_path.name
        else:
            self.mcap_path = self._final

    def abandon(self) -> None:
        """Close the file as it is, without a summary (after a write failed: it reads as unfinished)."""
        with self._lock:
            self._closed = True
            self._sink.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.mcap_path} is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: object, tb: object) -> None:
        # an exception (Ctrl-C, divergence, ...) before the end: marked as not finished
        self.close(FINISHED if kind is None else f"interrupted ({kind.__name__})")


