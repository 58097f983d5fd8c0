"""rosbag2-compatible MCAP recordings, written and read without ROS (no rclpy import).

A recording is either a rosbag2 *bag directory* (``BagWriter('run1')`` writes ``run1/run1_0.mcap``
and, on close, ``run1/metadata.yaml``; this is what ``ros2 bag record`` produces and what
``rosbags`` needs) or a single ``*.mcap`` file (``BagWriter('run1.mcap')``; enough for
``ros2 bag info/play <file>``, Foxglove and ``mcap_ros2.reader``).

The file follows rosbag2_storage_mcap (Jazzy): header profile ``ros2``; one schema per type,
encoding ``ros2msg``, named ``pkg/msg/Type``, whose data is the concatenated .msg definition
(see :mod:`ftc_core.msgdefs`); channels with ``message_encoding: cdr`` and the metadata
``offered_qos_profiles`` (YAML as rosbag2 writes it) and ``topic_type_hash``; log/publish time in
ns; a ``rosbag2`` metadata record with ``serialized_metadata`` (the bag metadata, version 9), our
own ``ftc_ros`` metadata record, zstd chunks, statistics, chunk/message/metadata indexes.

Crash safety: the mcap writer keeps the open chunk in memory and writes it (compressed, followed
by its message indexes) when it exceeds ``chunk_size`` bytes or on :meth:`BagWriter.flush`. We give
it an unbuffered file, so every finished chunk is in the OS as soon as it is written, and we also
finish the open chunk after ``flush_interval`` seconds of wall time; a SIGKILL therefore loses at
most the last ``min(chunk_size worth, flush_interval)`` of data. :class:`BagReader` reads such an
unfinished file record by record up to the last complete chunk.
"""

from __future__ import annotations

import functools
import io
import os
import struct
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap.writer import __version__ as _MCAP_VERSION

from .msgdefs import message_definition, normalize_type, type_hash

try:
    from . import __version__ as _FTC_VERSION
except ImportError:  # package init not there (yet)
    _FTC_VERSION = "0.0.0+unknown"

__all__ = [
    "INFINITE", "QosProfile", "offered_qos_yaml", "parse_offered_qos",
    "LOOP_QOS", "LATCHED_QOS", "CLOCK_QOS", "CLOCK_SUBSCRIPTION_QOS", "DIAGNOSTICS_QOS",
    "serialize", "deserialize", "serialize_joint_state", "deserialize_joint_state",
    "serialize_clock",
    "BagWriter", "WriterStats", "BagReader", "TopicNotFoundError", "message_definition",
]

LIBRARY = f"ftc_ros/{_FTC_VERSION} (mcap-python/{_MCAP_VERSION})"
ROSBAG2_METADATA_VERSION = 9  # Jazzy: QoS policies as strings

# ---------------------------------------------------------------------------------------------
# QoS

#: RMW_DURATION_INFINITE = {sec: 9223372036, nsec: 854775807}, i.e. INT64_MAX nanoseconds.
INFINITE = 2**63 - 1
# Foxy-era "infinite" values of Fast DDS / Connext; rosbag2 reads them as infinite too.
_FOXY_INFINITE = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF)}

# rmw enum values (rmw/types.h) <-> the strings of rmw_qos_*_to_str, as rosbag2 >= v9 stores them.
_POLICIES: dict[str, dict[int, str]] = {
    "history": {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"},
    "reliability": {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                    4: "best_available"},
    "durability": {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
                   4: "best_available"},
    "liveliness": {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
                   5: "best_available"},
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


@dataclass(frozen=True)
class QosProfile:
    """A publisher's offered QoS, as rosbag2 records it. Durations in ns; INFINITE is what the
    ROS graph reports for "unspecified" deadline/lifespan/lease and what a recorded bag contains."""

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: int = INFINITE
    lifespan: int = INFINITE
    liveliness: str = "automatic"
    liveliness_lease_duration: int = INFINITE
    avoid_ros_namespace_conventions: bool = False

    def __post_init__(self) -> None:
        for name, values in _POLICIES.items():
            if getattr(self, name) not in values.values():
                raise ValueError(f"QoS {name}={getattr(self, name)!r}: expected one of "
                                 f"{sorted(values.values())}")
        for name in _DURATIONS:
            if not 0 <= getattr(self, name) <= INFINITE:
                raise ValueError(f"QoS {name}={getattr(self, name)!r}: expected 0..INFINITE ns")
        if self.depth < 0:
            raise ValueError(f"QoS depth={self.depth}: expected >= 0")


def _duration_yaml(ns: int, indent: str) -> str:
    sec, nsec = divmod(ns, 1_000_000_000)
    return f"\n{indent}  sec: {sec}\n{indent}  nsec: {nsec}"


def offered_qos_yaml(profiles: Iterable[QosProfile] | QosProfile) -> str:
    """The ``offered_qos_profiles`` text rosbag2 (Jazzy, metadata v9) puts in channel metadata:
    ``YAML::Dump`` of a sequence of maps, policies as strings, no trailing newline; ``[]`` if empty.
    """
    if isinstance(profiles, QosProfile):
        profiles = [profiles]
    items = []
    for p in profiles:
        b = "false" if not p.avoid_ros_namespace_conventions else "true"
        items.append(
            f"- history: {p.history}\n  depth: {p.depth}\n  reliability: {p.reliability}\n"
            f"  durability: {p.durability}\n  deadline:{_duration_yaml(p.deadline, '  ')}\n"
            f"  lifespan:{_duration_yaml(p.lifespan, '  ')}\n  liveliness: {p.liveliness}\n"
            f"  liveliness_lease_duration:{_duration_yaml(p.liveliness_lease_duration, '  ')}\n"
            f"  avoid_ros_namespace_conventions: {b}")
    return "\n".join(items) if items else "[]"


def _policy(name: str, value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise ValueError(f"QoS {name}: unexpected value {value!r}")
    if isinstance(value, int):  # metadata <= v8
        return _POLICIES[name].get(value, "unknown")
    return value if value in _POLICIES[name].values() else "unknown"


def _duration_ns(value: Any) -> int:
    sec, nsec = int(value["sec"]), int(value["nsec"])
    if (sec, nsec) in _FOXY_INFINITE:
        return INFINITE
    return min(sec * 1_000_000_000 + nsec, INFINITE)


def parse_offered_qos(text: str | Sequence[Mapping[str, Any]] | None) -> list[QosProfile]:
    """Inverse of :func:`offered_qos_yaml`; also reads the integer enums of metadata <= v8."""
    if not text:
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if items is None:
        return []
    if not isinstance(items, list):
        raise ValueError(f"offered_qos_profiles: expected a YAML list, got {type(items).__name__}")
    out = []
    for it in items:
        kw: dict[str, Any] = {n: _policy(n, it[n]) for n in _POLICIES if n in it}
        kw.update({n: _duration_ns(it[n]) for n in _DURATIONS if n in it})
        if "depth" in it:
            kw["depth"] = int(it["depth"])
        if "avoid_ros_namespace_conventions" in it:
            kw["avoid_ros_namespace_conventions"] = bool(it["avoid_ros_namespace_conventions"])
        out.append(QosProfile(**kw))
    return out


#: Loop topics: reliable, keep_last 1000 (deep enough that lockstep never drops), volatile.
LOOP_QOS = QosProfile(depth=1000)
#: Latched status (/ftc/fault_detected, /ftc/plant/fault): reliable + transient_local, depth 1.
LATCHED_QOS = QosProfile(depth=1, durability="transient_local")
#: What the /clock publisher offers: reliable keep_last 10 (compatible with any subscriber) ...
CLOCK_QOS = QosProfile(depth=10)
#: ... while rclpy's TimeSource subscribes best effort, depth 1.
CLOCK_SUBSCRIPTION_QOS = QosProfile(depth=1, reliability="best_effort")
#: /diagnostics: reliable keep_last 100, volatile.
DIAGNOSTICS_QOS = QosProfile(depth=100)

# ---------------------------------------------------------------------------------------------
# CDR (de)serialization without rclpy


def _full_type(type_name: str) -> str:
    pkg, ns, name = normalize_type(type_name)
    return f"{pkg}/{ns}/{name}"


@functools.lru_cache(maxsize=None)
def _encoder(type_name: str):
    from mcap_ros2._dynamic import serialize_dynamic

    return serialize_dynamic(type_name, message_definition(type_name))[type_name]


@functools.lru_cache(maxsize=None)
def _decoder(type_name: str):
    from mcap_ros2._dynamic import generate_dynamic

    return generate_dynamic(type_name, message_definition(type_name))[type_name]


def _plain(v: Any) -> Any:
    """dicts -> namespaces, numpy arrays/scalars and tuples -> lists/Python scalars: what
    mcap_ros2's encoder takes (it looks a missing field up with getattr, so a dict would yield
    e.g. dict.values for a missing field named ``values``)."""
    if isinstance(v, dict):
        return SimpleNamespace(**{k: _plain(x) for k, x in v.items()})
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def serialize(type_name: str, msg: Mapping[str, Any] | Any) -> bytes:
    """CDR (little endian, with the 4-byte encapsulation header) of ``msg``, a dict of fields
    (nested dicts/lists; numpy arrays allowed) or an object with those attributes; missing fields
    take their defaults. Same bytes a Fast DDS publisher puts on the wire."""
    return _encoder(_full_type(type_name))(_plain(msg) if isinstance(msg, dict) else msg)


def deserialize(type_name: str, data: bytes) -> Any:
    """Decode CDR bytes into an object with one attribute per field (mcap_ros2 dynamic types)."""
    return _decoder(_full_type(type_name))(data)


_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def _cdr_string(s: str, offset: int) -> tuple[bytes, int]:
    """A CDR string starting at body offset ``offset`` (4-aligned): length incl. NUL, bytes, NUL."""
    b = s.encode("utf-8")
    return _U32.pack(len(b) + 1) + b + b"\x00", offset + 5 + len(b)


@functools.lru_cache(maxsize=1024)
def _joint_state_head(frame_id: str, names: tuple[str, ...]) -> tuple[bytes, int]:
    """Bytes after the stamp (frame_id and name[]) and the body offset where they end."""
    parts = []
    chunk, off = _cdr_string(frame_id, 8)
    parts.append(chunk)
    pad = -off % 4
    parts.append(b"\x00" * pad + _U32.pack(len(names)))
    off += pad + 4
    for n in names:
        pad = -off % 4
        chunk, off = _cdr_string(n, off + pad)
        parts.append(b"\x00" * pad + chunk)
    return b"".join(parts), off


def serialize_joint_state(stamp_ns: int, names: Sequence[str], position: Any,
                          velocity: Any = (), effort: Any = (), frame_id: str = "") -> bytes:
    """Fast path for sensor_msgs/msg/JointState: equal to ``serialize('sensor_msgs/msg/JointState',
    ...)`` and to the bytes a Fast DDS publisher sends; header.stamp = divmod(stamp_ns, 1e9)."""
    head, off = _joint_state_head(frame_id, tuple(names))
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    parts = [_CDR_LE, _STAMP.pack(sec, nsec), head]
    for values in (position, velocity, effort):
        a = np.asarray(values, dtype="<f8").reshape(-1)
        pad = -off % 4
        parts.append(b"\x00" * pad + _U32.pack(a.size))
        off += pad + 4
        if a.size:
            pad = -off % 8
            parts.append(b"\x00" * pad + a.tobytes())
            off += pad + 8 * a.size
    return b"".join(parts)


def serialize_clock(stamp_ns: int) -> bytes:
    """Fast path for rosgraph_msgs/msg/Clock (= ``serialize('rosgraph_msgs/msg/Clock', ...)``)."""
    return _CDR_LE + _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000))


def deserialize_joint_state(data: bytes) -> tuple[int, str, list[str], np.ndarray, np.ndarray,
                                                  np.ndarray]:
    """Fast decoder of a sensor_msgs/msg/JointState (CDR little endian):
    ``(stamp_ns, frame_id, names, position, velocity, effort)``; arrays are float64 copies."""
    if data[:2] != b"\x00\x01":
        raise ValueError("JointState: only little-endian plain CDR is supported")
    mv = memoryview(data)[4:]
    sec, nsec = _STAMP.unpack_from(mv, 0)
    (n,) = _U32.unpack_from(mv, 8)
    frame_id = bytes(mv[12:11 + n]).decode("utf-8")
    off = 12 + n
    off += -off % 4
    (count,) = _U32.unpack_from(mv, off)
    off += 4
    names = []
    for _ in range(count):
        off += -off % 4
        (n,) = _U32.unpack_from(mv, off)
        names.append(bytes(mv[off + 4:off + 3 + n]).decode("utf-8"))
        off += 4 + n
    arrays = []
    for _ in range(3):
        off += -off % 4
        (count,) = _U32.unpack_from(mv, off)
        off += 4
        if count:
            off += -off % 8
            arrays.append(np.frombuffer(mv, "<f8", count, off).astype(np.float64))
            off += 8 * count
        else:
            arrays.append(np.empty(0))
    return sec * 1_000_000_000 + nsec, frame_id, names, arrays[0], arrays[1], arrays[2]


# ---------------------------------------------------------------------------------------------
# Writing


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


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE, None: CompressionType.NONE}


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
    """

    def __init__(self, path: str | os.PathLike, *, compression: str | None = "zstd",
                 chunk_size: int = 1 << 19, metadata: Mapping[str, Mapping[str, str]] | None = None,
                 flush_interval: float | None = 1.0):
        path = Path(path)
        if compression not in _COMPRESSION:
            raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or 'none'")
        if path.suffix == ".mcap":
            self.bag_dir: Path | None = None
            self.mcap_path = path
        else:
            if path.exists() and (not path.is_dir() or any(path.iterdir())):
                raise FileExistsError(f"bag directory {path} exists and is not empty")
            path.mkdir(parents=True, exist_ok=True)
            self.bag_dir = path
            self.mcap_path = path / f"{path.name}_0.mcap"
        self.compression = "" if compression in (None, "", "none") else compression
        self.stats = WriterStats()
        self._flush_interval = flush_interval
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._closed = False
        self._sink = _RawFile(self.mcap_path)
        self._writer = Writer(self._sink, chunk_size=chunk_size,
                              compression=_COMPRESSION[compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        records = {k: dict(v) for k, v in (metadata or {}).items()}
        if "rosbag2" in records:
            raise ValueError("metadata record name 'rosbag2' is reserved (written on close)")
        records["ftc_ros"] = {"version": _FTC_VERSION, "writer": LIBRARY,
                              **records.get("ftc_ros", {})}
        for name in ["ftc_ros", *(k for k in records if k != "ftc_ros")]:
            self.add_metadata(name, records[name])
        self._mark = (self._sink.tell(), time.monotonic())

    # -- topics and messages

    def add_topic(self, topic: str, type_name: str,
                  qos_profiles: Sequence[QosProfile] | QosProfile = (QosProfile(),)) -> None:
        """Register ``topic`` of ``type_name`` (``pkg/msg/Type`` or ``pkg/Type``) with the QoS
        profiles its publishers offer. Registering the same topic and type again is a no-op."""
        full = _full_type(type_name)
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
            s.first_log_time = log_time_ns if s.first_log_time is None else min(s.first_log_time,
                                                                               log_time_ns)
            s.last_log_time = log_time_ns if s.last_log_time is None else max(s.last_log_time,
                                                                             log_time_ns)
            s.bytes_written = self._sink.tell()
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
            "offered_qos_profiles": yaml.safe_load(offered_qos_yaml(t.qos)),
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

    def close(self) -> None:
        """Write the ``rosbag2`` metadata record, the summary (statistics, indexes) and the footer;
        in directory mode also ``metadata.yaml``. Idempotent."""
        with self._lock:
            if self._closed:
                return
            try:
                meta = self.bag_metadata()
                self._writer.add_metadata(
                    "rosbag2", {"serialized_metadata": yaml.safe_dump(meta, sort_keys=False)})
                self._writer.finish()
                self.stats.bytes_written = self._sink.tell()
            finally:
                self._closed = True
                self._sink.close()
            if self.bag_dir is not None:
                text = yaml.safe_dump({"rosbag2_bagfile_information": meta}, sort_keys=False)
                (self.bag_dir / "metadata.yaml").write_text(text, encoding="utf-8")

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.mcap_path} is closed")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Reading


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
    ``truncated = True`` and one warning.

    ``topics``: {topic: (type_name, [QosProfile])}; ``metadata``: {record name: {key: value}};
    ``counts``: {topic: number of messages}.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = self._mcap_file(Path(path))
        self.topics: dict[str, tuple[str, list[QosProfile]]] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.counts: dict[str, int] = {}
        self.truncated = False
        self._recovered: list[tuple[int, str, bytes]] | None = None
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
        self.counts.setdefault(channel.topic, 0)

    def _read_summary(self, f: Any, summary: Any) -> None:
        for channel in summary.channels.values():
            self._add_channel(channel, summary.schemas)
        if summary.statistics is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                self.counts[summary.channels[cid].topic] = n
        f.seek(0)
        for record in make_reader(f).iter_metadata():
            self.metadata[record.name] = dict(record.metadata)

    def _recover(self, f: Any) -> None:
        """Stream the complete records of an unfinished file; keep the messages of whole chunks."""
        size = os.fstat(f.fileno()).st_size
        f.seek(0)
        if f.read(8) != _MCAP_MAGIC:
            raise ValueError(f"{self.path} is not an MCAP file")
        end = _complete_prefix(f, size)
        f.seek(0)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        messages: list[tuple[int, str, bytes]] = []
        chunks = 0
        finished = False

        def take(record: Any) -> bool:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
                self._add_channel(record, schemas)
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None:
                    return False
                messages.append((record.log_time, channel.topic, record.data))
                self.counts[channel.topic] += 1
            return True

        try:
            for record in StreamReader(_Bounded(f, end), emit_chunks=True).records:
                if isinstance(record, Chunk):
                    inner = breakup_chunk(record, validate_crc=True)  # raises on a damaged chunk
                    if not all(take(r) for r in inner):
                        break
                    chunks += 1
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Footer):
                    finished = True
                    break
                elif not take(record):
                    break
        except Exception:  # noqa: BLE001 - anything after the last good record is garbage
            pass
        messages.sort(key=lambda m: m[0])  # stable: file order among equal log times
        self._recovered = messages
        self.truncated = not finished
        if finished:  # complete, merely without a summary section
            return
        warnings.warn(f"{self.path}: unfinished MCAP file (no summary/footer); recovered "
                      f"{len(messages)} messages from {chunks} complete chunks", stacklevel=3)

    def _check_topics(self, topics: Iterable[str] | str | None) -> list[str] | None:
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
        wanted = self._check_topics(topics)
        if self._recovered is not None:
            keep = None if wanted is None else set(wanted)
            for log_time, topic, data in self._recovered:
                if keep is None or topic in keep:
                    yield topic, log_time, data
            return
        with open(self.path, "rb") as f:
            for _, channel, message in make_reader(f).iter_messages(topics=wanted,
                                                                    log_time_order=True):
                yield channel.topic, message.log_time, message.data

    def joint_states(self, topic: str, *, clock: str = "stamp"
                     ) -> tuple[np.ndarray, list[str], np.ndarray, np.ndarray, np.ndarray]:
        """All messages of a sensor_msgs/msg/JointState topic as arrays:
        ``(t_ns (N,) int64, names, position (N, m), velocity (N, m_v), effort (N, m_e))``.
        ``clock``: 'stamp' (header.stamp) or 'log' (log time). The names must not change; each
        array must have the same length in every message, or be empty in some (rows of NaN)."""
        self._check_topics([topic])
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

