"""The messages of some channels of a finished MCAP file, read chunk by chunk through its chunk index and
message indexes: much faster than mcap's generic reader, which orders every message through a heap."""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

_CHUNK_HEAD = struct.Struct("<QQQI")       # message start/end time, uncompressed size, crc
_RECORD_HEAD = struct.Struct("<BQ")        # opcode, record length
_MESSAGE_HEAD = struct.Struct("<HIQ")      # channel id, sequence, log time (then publish time, data)
_MESSAGE = 0x05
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


def chunked_messages(f: Any, summary: Any, topics: list[str]) -> Messages:
    """(log times (N,) int64, data) per topic in file order, from the open file ``f`` and its mcap
    ``summary`` (which must have chunk indexes)."""
    channels = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
    out: _Parts = {topic: ([], []) for topic in topics}
    for index in summary.chunk_indexes:
        f.seek(index.chunk_start_offset)
        records = _chunk_records(f.read(index.chunk_length))
        offsets = index.message_index_offsets
        if offsets and index.message_index_length:
            base = min(offsets.values())
            f.seek(base)
            _indexed(records, f.read(index.message_index_length), base, offsets, channels, out)
        else:
            _walk(records, channels, out)
    return {topic: (np.concatenate(times) if times else np.empty(0, np.int64), datas)
            for topic, (times, datas) in out.items()}
