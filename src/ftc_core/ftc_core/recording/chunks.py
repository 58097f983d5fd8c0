"""The messages of some channels of a finished MCAP file, read chunk by chunk through its chunk index and
message indexes: much faster than mcap's generic reader, which orders every message through a heap.
Each chunk's data is checked against its CRC as it is decompressed (:func:`checked_records`): the readers
here skip a damaged chunk, never reading it as if it were whole, and say which they skipped."""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np

_CHUNK_HEAD = struct.Struct("<QQQI")       # message start/end time, uncompressed size, crc
_RECORD_HEAD = struct.Struct("<BQ")        # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQ")      # channel id, sequence, log time (then publish time, data)
_MESSAGE = 0x05
_MESSAGE_INDEX = 0x07
_DATA = 9 + _MESSAGE_HEAD.size + 8         # message data offset in its record (after the publish time)

Messages = dict[str, tuple[np.ndarray, list[bytes]]]
_Parts = dict[str, tuple[list[np.ndarray], list[bytes]]]


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise ValueError(f"compression {compression!r}")


def _walk(records: bytes, channels: dict[int, str], out: _Parts) -> None:
    """Every message record of an uncompressed chunk, record by record."""
    pos, end = 0, len(records)
    record, message = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    times: dict[str, list[int]] = {topic: [] for topic in out}
    while pos < end:
        opcode, length = record(records, pos)
        if opcode == _MESSAGE:
            cid, _, log_time = message(records, pos + 9)
            if cid in channels:
                times[channels[cid]].append(log_time)
                out[channels[cid]][1].append(records[pos + _DATA:pos + 9 + length])
        pos += 9 + length
    for topic, chunk_times in times.items():
        out[topic][0].append(np.array(chunk_times, np.int64))


def _indexed(records: bytes, index_bytes: bytes, base: int, offsets: dict[int, int], channels: dict[int, str],
             out: _Parts) -> None:
    """The messages of the wanted channels of a chunk located through its message index records
    (channel id, then (log time, offset) pairs), without walking the other records."""
    rec = np.frombuffer(records, np.uint8)
    for cid, topic in channels.items():
        if cid not in offsets:
            continue
        at = offsets[cid] - base + 9 + 2                              # opcode, length, channel id
        count = int.from_bytes(index_bytes[at:at + 4], "little") // 16
        pairs = np.frombuffer(index_bytes, "<u8", count=2 * count, offset=at + 4).reshape(count, 2)
        starts = pairs[:, 1].astype(np.int64)
        lengths = rec[(starts + 1)[:, None] + np.arange(8)].copy().view("<u8")[:, 0].astype(np.int64)
        times, datas = out[topic]
        times.append(pairs[:, 0].astype(np.int64))
        datas.extend(records[a:b] for a, b in zip((starts + _DATA).tolist(), (starts + 9 + lengths).tolist()))


def _chunk_records(chunk: bytes) -> bytes:
    """The uncompressed records of one chunk record (opcode and length included)."""
    off = 9 + _CHUNK_HEAD.size                                       # opcode + length, then the head
    size = _CHUNK_HEAD.unpack_from(chunk, 9)[2]
    n = int.from_bytes(chunk[off:off + 4], "little")
    compression = chunk[off + 4:off + 4 + n].decode()
    off += 4 + n
    length = int.from_bytes(chunk[off:off + 8], "little")
    return _decompress(compression, chunk[off + 8:off + 8 + length], size)


def checked_records(chunk: bytes) -> tuple[bytes | None, str]:
    """(uncompressed records, '') of the chunk record ``chunk``; (None, why) when it is damaged."""
    try:
        _, _, size, crc = _CHUNK_HEAD.unpack_from(chunk, 9)
        records = _chunk_records(chunk)
    except Exception:  # noqa: BLE001 - a damaged header or compressed stream, whatever the codec says
        return None, "does not decompress"
    if len(records) != size:
        return None, "wrong size"
    if crc and zlib.crc32(records) != crc:
        return None, "CRC mismatch"
    return records, ""


def chunk_problems(f: Any, summary: Any) -> dict[int, str]:
    """{position in the chunk index: why} of the damaged chunks."""
    problems = {}
    for i, index in enumerate(summary.chunk_indexes):
        f.seek(index.chunk_start_offset)
        _, problem = checked_records(f.read(index.chunk_length))
        if problem:
            problems[i] = problem
    return problems


def indexed_counts(f: Any, index: Any) -> dict[int, int] | None:
    """Messages per channel id of one chunk, from its message index records (None: unreadable)."""
    counts = {}
    try:
        for cid, offset in index.message_index_offsets.items():
            f.seek(offset)
            head = f.read(9 + 2 + 4)
            opcode, _ = _RECORD_HEAD.unpack_from(head)
            if opcode != _MESSAGE_INDEX or int.from_bytes(head[9:11], "little") != cid:
                return None
            counts[cid] = int.from_bytes(head[11:15], "little") // 16
    except (struct.error, OSError):
        return None
    return counts


def _counted(records: bytes) -> dict[int, int]:
    """Messages per channel id of a chunk's uncompressed records."""
    counts: dict[int, int] = {}
    pos, end = 0, len(records)
    while pos < end:
        opcode, length = _RECORD_HEAD.unpack_from(records, pos)
        if opcode == _MESSAGE:
            cid = int.from_bytes(records[pos + 9:pos + 11], "little")
            counts[cid] = counts.get(cid, 0) + 1
        pos += 9 + length
    return counts


def chunk_counts(f: Any, summary: Any) -> list[dict[int, int] | None]:
    """Messages per channel id of every chunk (None: not known), from its message index records, or
    for a whole chunk whose message index is damaged, from its records."""
    found = []
    for index in summary.chunk_indexes:
        counts = indexed_counts(f, index)
        if counts is None:
            f.seek(index.chunk_start_offset)
            records, _ = checked_records(f.read(index.chunk_length))
            counts = _counted(records) if records is not None else None
        found.append(counts)
    return found


def channel_time_range(f: Any, summary: Any, channel_id: int) -> tuple[int, int] | None:
    """(first, last) log time of a channel's messages, from the message indexes of the first and the last
    chunk holding it (None: no chunk holds it, or an index is unreadable)."""
    holding = [index for index in summary.chunk_indexes if channel_id in index.message_index_offsets]
    ends = []
    for index in (holding[0], holding[-1]) if holding else ():
        f.seek(index.message_index_offsets[channel_id])
        head = f.read(9 + 2 + 4)
        if len(head) < 15 or head[0] != _MESSAGE_INDEX:
            return None
        count = int.from_bytes(head[11:15], "little") // 16
        pairs = np.frombuffer(f.read(16 * count), "<u8")
        if pairs.size != 2 * count or count == 0:
            return None
        times = pairs[0::2]
        ends.append((int(times.min()), int(times.max())))
    return (ends[0][0], ends[-1][1]) if ends else None


def chunked_messages(f: Any, summary: Any, topics: list[str], skip: frozenset[int] = frozenset()
                     ) -> tuple[Messages, dict[int, str]]:
    """(log times (N,) int64, data) per topic in file order, from the open file ``f`` and its mcap
    ``summary`` (which must have chunk indexes), the chunks at the positions ``skip`` left out; and the
    damaged chunks found on the way ({position: why}, also left out)."""
    channels = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
    out: _Parts = {topic: ([], []) for topic in topics}
    problems = {}
    for i, index in enumerate(summary.chunk_indexes):
        if i in skip:
            continue
        f.seek(index.chunk_start_offset)
        records, problem = checked_records(f.read(index.chunk_length))
        if problem:
            problems[i] = problem
            continue
        offsets = index.message_index_offsets
        if offsets and index.message_index_length:
            base = min(offsets.values())
            f.seek(base)
            _indexed(records, f.read(index.message_index_length), base, offsets, channels, out)
        else:
            _walk(records, channels, out)
    return {topic: (np.concatenate(times) if times else np.empty(0, np.int64), datas)
            for topic, (times, datas) in out.items()}, problems


def ordered_messages(f: Any, summary: Any, topics: list[str] | None, skip: frozenset[int]
                     ) -> list[tuple[int, str, bytes]]:
    """(log time, topic, data) of ``topics`` (None: all) in log-time order, ties in file order, the
    chunks at the positions ``skip`` left out."""
    channels = {cid: ch.topic for cid, ch in summary.channels.items() if topics is None or ch.topic in topics}
    found: list[tuple[int, str, bytes]] = []
    for i, index in enumerate(summary.chunk_indexes):
        if i in skip:
            continue
        f.seek(index.chunk_start_offset)
        records, problem = checked_records(f.read(index.chunk_length))
        if problem:                        # skip lists every damaged chunk: not reached
            continue
        pos, end = 0, len(records)
        while pos < end:
            opcode, length = _RECORD_HEAD.unpack_from(records, pos)
            if opcode == _MESSAGE:
                cid, _, log_time = _MESSAGE_HEAD.unpack_from(records, pos + 9)
                if cid in channels:
                    found.append((log_time, channels[cid], records[pos + _DATA:pos + 9 + length]))
            pos += 9 + length
    found.sort(key=lambda m: m[0])
    return found
