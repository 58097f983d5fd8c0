"""The CDR wire format of the loop's messages, encoded and decoded by hand (no rclpy): the nodes
publish and read sensor_msgs/JointState and rosgraph_msgs/Clock as raw bytes on their hot path."""

from __future__ import annotations

import functools
import struct
from typing import Any, Sequence

import numpy as np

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


def _stamp_rows(stamps_ns) -> np.ndarray:
    """header.stamp (sec, nanosec) of each stamp as K rows of 8 bytes."""
    stamps = np.asarray(stamps_ns, np.int64)
    out = np.empty(stamps.size, [("sec", "<i4"), ("nanosec", "<u4")])
    out["sec"], out["nanosec"] = np.divmod(stamps, 1_000_000_000)
    return out.view(np.uint8).reshape(stamps.size, 8)


def clock_rows(stamps_ns) -> np.ndarray:
    """K Clocks at once (uint8, K x 12): row k equals ``serialize_clock(stamps_ns[k])``."""
    stamps = _stamp_rows(stamps_ns)
    return np.hstack([np.tile(np.frombuffer(_CDR_LE, np.uint8), (len(stamps), 1)), stamps])


def serialize_clock(stamp_ns: int) -> bytes:
    """Fast path for rosgraph_msgs/msg/Clock (= ``serialize('rosgraph_msgs/msg/Clock', ...)``)."""
    return _CDR_LE + _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000))


def serialize_bool(value: bool) -> bytes:
    """std_msgs/msg/Bool as Fast DDS writes it (the body padded to 4 bytes with zeros; rclpy's
    serialize_message leaves that padding uninitialized)."""
    return _CDR_LE + (b"\x01" if value else b"\x00") + b"\x00\x00\x00"


def serialize_string(text: str) -> bytes:
    """std_msgs/msg/String as Fast DDS writes it (zero padding to 4 bytes)."""
    body, end = _cdr_string(text, 0)
    return _CDR_LE + body + b"\x00" * (-end % 4)


def serialize_uint64(value: int) -> bytes:
    """std_msgs/msg/UInt64."""
    return _CDR_LE + struct.pack("<Q", value)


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


class JointStateLayout:
    """The exact bytes of the JointStates one topic carries (empty frame_id, these names, one value per name
    in `field`, the other arrays empty): a message is encoded into and read from that template instead
    of being serialized and decoded field by field (the names of every message compared as one block)."""

    def __init__(self, names: Sequence[str], field: str = "position", frame_id: str = ""):
        if field not in ("position", "effort"):
            raise ValueError(f"field must be 'position' or 'effort', not {field!r}")
        self.names, self.field = tuple(names), field
        zeros = np.zeros(len(self.names))
        template = serialize_joint_state(0, self.names, zeros if field == "position" else (),
                                         effort=zeros if field == "effort" else (), frame_id=frame_id)
        values_at = _values_offset(_joint_state_head(frame_id, self.names)[1], field)
        self._values_at, self._values_end = values_at, values_at + 8 * len(self.names)
        self._middle = template[12:values_at]                     # after the stamp: names, counts, padding
        self._tail = template[self._values_end:]                  # the empty arrays after the values
        self._length = len(template)
        self._floats = struct.Struct(f"<{len(self.names)}d")
        # a message whose values are written in place (values) and sent with a stamp (stamped): a node's
        # compiled step writes its output straight into it
        self._message = bytearray(template)
        self.values = np.frombuffer(self._message, "<f8", len(self.names), values_at)

    def encode(self, stamp_ns: int, values) -> bytes:
        """The message stamped `stamp_ns` carrying `values` (equal to serialize_joint_state's bytes)."""
        a = values if type(values) is np.ndarray else np.asarray(values, float)
        if a.size != len(self.names):
            raise ValueError(f"expected {len(self.names)} values, got {a.size}")
        return b"".join((_CDR_LE, _STAMP.pack(*divmod(int(stamp_ns), 1_000_000_000)), self._middle,
                         a.astype("<f8", copy=False).tobytes(), self._tail))

    def stamped(self, stamp_ns: int) -> bytes:
        """The message stamped `stamp_ns` carrying what `values` holds (written by one thread at a time)."""
        _STAMP.pack_into(self._message, 4, *divmod(stamp_ns, 1_000_000_000))
        return bytes(self._message)

    def rows(self, stamps_ns, values) -> np.ndarray:
        """K messages at once, one row of bytes each (uint8, K x length): row k equals
        ``encode(stamps_ns[k], values[k])``."""
        stamps = np.asarray(stamps_ns, np.int64)
        a = np.ascontiguousarray(np.asarray(values, "<f8").reshape(stamps.size, -1))
        if a.shape[1] != len(self.names):
            raise ValueError(f"expected {len(self.names)} values a row, got {a.shape[1]}")
        rows = np.tile(np.frombuffer(self.encode(0, np.zeros(len(self.names))), np.uint8), (stamps.size, 1))
        rows[:, 4:12] = _stamp_rows(stamps)
        rows[:, self._values_at:self._values_end] = a.view(np.uint8).reshape(stamps.size, -1)
        return rows

    def decode(self, data: bytes) -> tuple[int, tuple[float, ...]] | None:
        """``(stamp_ns, values)`` of a little-endian message with exactly this layout, the values a tuple (for
        a few values, several times cheaper than an array and its checks); None for any other message
        (decode it with :func:`deserialize_joint_state`)."""
        if (len(data) != self._length or not data.startswith(b"\x00\x01") or not data.startswith(self._middle, 12)
                or not data.endswith(self._tail)):
            return None
        sec, nsec = _STAMP.unpack_from(data, 4)
        return sec * 1_000_000_000 + nsec, self._floats.unpack_from(data, self._values_at)


def _values_offset(head_end: int, field: str) -> int:
    """Where the doubles of `field` start in a JointState whose name[] ends at body offset `head_end`, whose
    `field` is the only array not empty (the CDR alignment of serialize_joint_state)."""
    off = head_end + (-head_end % 4) + 4                     # position's count
    if field == "effort":
        off += 4 + 4                                         # velocity's and effort's counts, position empty
    return 4 + off + (-off % 8)
