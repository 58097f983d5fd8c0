"""The MCAP records of a recording, laid out as mcap's own ``Writer`` lays them out with its default options
(chunks, every index, schemas and channels repeated in the summary, statistics, summary offsets, summary
CRC), so that a file reads the same in every MCAP reader; besides one message at a time (the recorder) it
takes a block of ready message records at once (:meth:`McapStream.add_records`: a simulated run's steps,
built with numpy), split into chunks at the same places as message by message. The fixed records go
through mcap's own record classes."""

from __future__ import annotations

import struct
import zlib
from collections import OrderedDict

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["MAGIC", "MESSAGE_HEAD", "McapStream"]

MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
#: A message record's head: opcode, record length, channel id, sequence, log time, publish time.
MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_HEAD_DTYPE = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                                ("log_time", "<u8"), ("publish_time", "<u8")])    # = MESSAGE_HEAD, packed
_INDEX_HEAD = struct.Struct("<BQHI")


def _compressor(compression: str, zstd_level: int):
    if compression == "zstd":
        import zstandard
        return lambda data: zstandard.compress(data, zstd_level)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.compress
    return None


def _serialized(records) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


class McapStream:
    """MCAP records into ``sink`` (``write(bytes)``, ``tell()``); ``compression`` 'zstd' (at ``zstd_level``,
    3 as in mcap's writer), 'lz4' or ''. A chunk is finished after the message that takes it beyond
    ``chunk_size`` bytes, on :meth:`flush` and on :meth:`finish`; schemas and channels go into the open
    chunk, as mcap's writer puts them."""

    def __init__(self, sink, *, chunk_size: int, compression: str, zstd_level: int = 3):
        self._sink, self._chunk_size = sink, chunk_size
        self._compression, self._compress = compression, _compressor(compression, zstd_level)
        self._records = RecordBuilder()
        self._schemas: OrderedDict[int, Schema] = OrderedDict()
        self._channels: OrderedDict[int, Channel] = OrderedDict()
        # the summary's chunk indexes, one per chunk until the file is closed, as the records the summary
        # holds: ~160 bytes a chunk, where a ChunkIndex object with its dict took ~900 (the recorder's
        # RSS grew by that, two chunks a second)
        self._chunk_indexes = RecordBuilder()
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(message_count=0, schema_count=0, channel_count=0, attachment_count=0,
                                 metadata_count=0, chunk_count=0, message_start_time=0, message_end_time=0,
                                 channel_message_counts={})
        self._chunk = bytearray()
        self._reset_chunk()

    def _reset_chunk(self) -> None:
        self._chunk.clear()
        self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        # the chunk's messages for its message indexes: channel ids, log times, offsets, in pieces
        self._messages: tuple[list, list, list] = ([], [], [])

    def _emit(self) -> None:
        self._sink.write(self._records.end())

    def start(self, profile: str, library: str) -> None:
        self._sink.write(MAGIC)
        Header(profile, library).write(self._records)
        self._emit()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._into_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=metadata)
        self._channels[channel.id] = channel
        self._stats.channel_count += 1
        self._into_chunk(channel)
        return channel.id

    def _into_chunk(self, record) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += builder.end()
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict) -> None:
        """A metadata record, outside chunks (the open chunk stays open, as in mcap's writer)."""
        self._emit()
        offset = self._sink.tell()
        self._stats.metadata_count += 1
        Metadata(name=name, metadata=data).write(self._records)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=self._records.count, name=name))
        self._emit()

    # -- messages

    def _count(self, channel_id: int, count: int, first: int, last: int) -> None:
        s = self._stats
        s.message_start_time = first if s.message_count == 0 else min(first, s.message_start_time)
        s.message_end_time = max(last, s.message_end_time)
        s.channel_message_counts[channel_id] = s.channel_message_counts.get(channel_id, 0) + count
        s.message_count += count

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        self._count(channel_id, 1, log_time, log_time)
        offset = len(self._chunk)
        self._chunk += MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                                         publish_time)
        self._chunk += data
        self._chunk_start = log_time if self._chunk_messages == 0 else min(log_time, self._chunk_start)
        self._chunk_end = max(log_time, self._chunk_end)
        self._chunk_messages += 1
        ids, times, offsets = self._messages
        if not ids or type(ids[-1]) is not list:
            ids.append([]), times.append([]), offsets.append([])
        ids[-1].append(channel_id), times[-1].append(log_time), offsets[-1].append(offset)
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def add_records(self, records: np.ndarray, starts: np.ndarray, channel_ids: np.ndarray,
                    log_times: np.ndarray) -> None:
        """Message records laid end to end in ``records`` (uint8), record i from ``starts[i]``, on channel
        ``channel_ids[i]`` at ``log_times[i]``: the same file as :meth:`add_message` one by one."""
        m = starts.size
        if m == 0:
            return
        ends = np.append(starts[1:], records.size).astype(np.int64)
        lo, hi = int(log_times.min()), int(log_times.max())
        ids, first, counts = np.unique(channel_ids, return_index=True, return_counts=True)
        for k in np.argsort(first):                   # the statistics list channels as they first appear
            self._count(int(ids[k]), int(counts[k]), lo, hi)
        i = 0
        while i < m:
            # the first message after which the chunk exceeds chunk_size ends this part (mcap's rule)
            room = self._chunk_size - len(self._chunk) + int(starts[i])
            j = min(int(np.searchsorted(ends, room, side="right")), m - 1)
            j = max(j, i)
            self._append_part(records, starts[i:j + 1], int(ends[j]), channel_ids[i:j + 1], log_times[i:j + 1])
            if len(self._chunk) > self._chunk_size:
                self._finish_chunk()
            i = j + 1

    def add_steps(self, channel_ids, first_sequences, payloads, log_times: np.ndarray) -> None:
        """K steps of one message on each channel in turn: message k of channel j has the CDR row k of
        ``payloads[j]`` (uint8, K x its length), sequence ``first_sequences[j] + k`` and log and publish
        time ``log_times[k]``."""
        K = log_times.size
        lengths = [MESSAGE_HEAD.size + p.shape[1] for p in payloads]
        slot_offsets = np.cumsum([0] + lengths[:-1])
        rows = np.empty((K, sum(lengths)), np.uint8)
        for cid, sequence, payload, offset in zip(channel_ids, first_sequences, payloads, slot_offsets):
            head = np.empty(K, _MESSAGE_HEAD_DTYPE)
            head["opcode"], head["length"], head["channel"] = Opcode.MESSAGE, 22 + payload.shape[1], cid
            head["sequence"] = sequence + np.arange(K)
            head["log_time"] = head["publish_time"] = log_times
            data = offset + MESSAGE_HEAD.size
            rows[:, offset:data] = head.view(np.uint8).reshape(K, -1)
            rows[:, data:data + payload.shape[1]] = payload
        starts = (np.arange(K)[:, None] * rows.shape[1] + slot_offsets).ravel()
        self.add_records(rows.reshape(-1), starts, np.tile(channel_ids, K), np.repeat(log_times, len(channel_ids)))

    def _append_part(self, records, starts, end, channel_ids, log_times) -> None:
        base = len(self._chunk) - int(starts[0])
        self._chunk += records[int(starts[0]):end].data
        first, last = int(log_times.min()), int(log_times.max())
        self._chunk_start = first if self._chunk_messages == 0 else min(first, self._chunk_start)
        self._chunk_end = max(last, self._chunk_end)
        self._chunk_messages += starts.size
        for pieces, values in zip(self._messages, (channel_ids, log_times, starts + base)):
            pieces.append(values)

    def _finish_chunk(self) -> None:
        if self._chunk_messages == 0:
            return
        self._stats.chunk_count += 1
        data = bytes(self._chunk)
        compressed = self._compress(data) if self._compress else data
        chunk = Chunk(compression=self._compression, data=compressed, message_start_time=self._chunk_start,
                      message_end_time=self._chunk_end, uncompressed_crc=zlib.crc32(data),
                      uncompressed_size=len(data))
        self._emit()
        chunk_offset = self._sink.tell()
        chunk.write(self._records)
        index = ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                           chunk_start_offset=chunk_offset, chunk_length=self._records.count,
                           message_index_offsets={}, message_index_length=0, compression=self._compression,
                           compressed_size=len(compressed), uncompressed_size=len(data))
        self._emit()
        index_offset = self._sink.tell()
        ids, times, offsets = (np.concatenate([np.asarray(p, dtype) for p in pieces])
                               for pieces, dtype in zip(self._messages, (np.int64, "<u8", "<u8")))
        order = np.argsort(ids, kind="stable")         # each channel's messages together, still in order
        ids, rows = ids[order], np.column_stack((times[order], offsets[order]))
        bounds = np.flatnonzero(np.diff(ids)) + 1
        parts, length = [], 0
        for group in sorted(np.split(np.arange(ids.size), bounds), key=lambda g: order[g[0]]):
            cid, entries = int(ids[group[0]]), rows[group[0]:group[-1] + 1].tobytes()
            index.message_index_offsets[cid] = index_offset + length
            parts.append(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + len(entries), cid, len(entries)) + entries)
            length += len(parts[-1])
        index.message_index_length = length
        self._sink.write(b"".join(parts))
        index.write(self._chunk_indexes)
        self._reset_chunk()

    def flush(self) -> None:
        self._finish_chunk()
        self._emit()

    # -- the end

    def finish(self) -> None:
        """The last chunk, the data end, the summary (schemas, channels, statistics, chunk, attachment
        and metadata indexes, their offsets), the footer with the summary's CRC and the closing magic."""
        self._finish_chunk()
        DataEnd(0).write(self._records)
        self._emit()
        summary_start = self._sink.tell()
        summary = RecordBuilder()
        groups = ((Opcode.SCHEMA, _serialized(self._schemas.values())),
                  (Opcode.CHANNEL, _serialized(self._channels.values())),
                  (Opcode.STATISTICS, _serialized([self._stats])), (Opcode.CHUNK_INDEX, self._chunk_indexes.end()),
                  (Opcode.ATTACHMENT_INDEX, b""), (Opcode.METADATA_INDEX, _serialized(self._metadata_indexes)))
        offsets = []
        for opcode, records in groups:
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + summary.count,
                                         group_length=len(records)))
            summary.write(records)
        offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        data = summary.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), zlib.crc32(data))
        self._sink.write(data)
        Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc).write(self._records)
        self._emit()
        self._sink.write(MAGIC)

