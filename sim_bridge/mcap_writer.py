"""A lean, crash-safe MCAP writer for one run's recording.

Why not `mcap.writer.Writer`: it spends several us of Python per message (a dataclass,
a dozen small writes and seeks into a BytesIO), which alone is the recorder's
whole budget. Here a message is one `struct.pack` and two `bytearray` appends;
every other record (header, schemas, channels, chunks, indexes, metadata,
summary, footer) is serialised by the `mcap` package's own record classes, and
the tests read every file back with `mcap`'s readers, CRCs checked.

Crash safety: schemas, channels and metadata are written outside chunks the
moment they are registered, and each chunk is written (with its message
indexes) by one unbuffered `write` as soon as it is full or `flush()` is called.
So after a kill -9 the file holds every chunk finished before it, and nothing
after the last finished chunk is needed to read them.

Memory that does not grow with the recording: the summary needs one chunk index per chunk
(with an offset per channel in it), and a run writes chunks for as long as it goes, at least
one per flush. So each chunk index is serialised as its chunk is written and kept in an
anonymous temporary file beside the recording (gone with the process, even after a kill -9),
and copied into the summary at `finish`. Everything else kept until then is one entry per
schema, channel or metadata record.
"""

from __future__ import annotations

import struct
import tempfile
import zlib
from pathlib import Path
from typing import Callable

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

MAGIC = b"\x89MCAP0\r\n"

# opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8
# opcode, record length, channel id, byte length of the (log time, offset) array
_MESSAGE_INDEX_HEADER = struct.Struct("<BQHI")
_COPY_BLOCK = 1 << 16  # bytes of the spilled chunk indexes copied into the summary at a time


def _compressor(name: str) -> Callable[[bytes], bytes]:
    if name == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=1).compress
    if name == "lz4":
        import lz4.frame

        return lz4.frame.compress
    if name == "":
        return bytes
    raise ValueError(f"unknown chunk compression {name!r} (use zstd, lz4 or '')")


def _serialise(*records) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


class ChunkedMcapWriter:
    """Writes an MCAP file: header, schemas/channels/metadata as they come,
    messages in chunks of about `chunk_size` bytes, and the summary at `finish`."""

    def __init__(
        self,
        path,
        *,
        chunk_size: int = 64 * 1024,
        compression: str = "zstd",
        profile: str = "",
        library: str = "swarm sim_bridge",
    ):
        self._compress = _compressor(compression)
        self._compression = compression
        self._chunk_size = chunk_size
        # the summary's chunk index records, serialised, until `finish` (see the module's docs)
        self._chunk_index_file = tempfile.TemporaryFile(
            dir=Path(path).resolve().parent, prefix=".chunk-indexes-"
        )
        self._file = open(path, "wb", buffering=0)
        self._chunk_count = 0
        self._offset = 0
        self._data_crc = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_counts: dict[int, int] = {}
        self._start_time: int | None = None
        self._end_time = 0
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> flat [log_time, offset, ...]
        self._finished = False
        self._write(MAGIC + _serialise(Header(profile=profile, library=library)))

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # unbuffered writes may be partial
            written = self._file.write(view)
            view = view[written:]
        self._data_crc = zlib.crc32(data, self._data_crc)
        self._offset += len(data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._write(_serialise(schema))
        return schema.id

    def register_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._index[channel.id] = []
        self._message_counts[channel.id] = 0
        self._write(_serialise(channel))
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush()
        record = _serialise(Metadata(name=name, metadata=data))
        self._metadata_indexes.append(
            MetadataIndex(offset=self._offset, length=len(record), name=name)
        )
        self._write(record)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        chunk = self._chunk
        index = self._index[channel_id]
        index.append(log_time)
        index.append(len(chunk))
        chunk += _MESSAGE_HEADER.pack(
            Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, 0, log_time, publish_time
        )
        chunk += data
        if len(chunk) >= self._chunk_size:
            self._finish_chunk()

    def flush(self) -> None:
        """Write the chunk in progress, if any; the OS then holds everything so far."""
        if self._chunk:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        data = bytes(self._chunk)
        self._chunk.clear()
        # each channel's message index, built before the chunk record (whose times span
        # them all); the offsets inside the file follow once the chunk's length is known
        indexes: list[tuple[int, bytes]] = []
        start = end = None
        for channel, entries in self._index.items():
            if not entries:
                continue
            times = entries[0::2]
            ordered = sorted(times)
            if times != ordered:
                # e.g. a fault recorded at its own (earlier) time: keep the index in time order
                pairs = sorted(zip(times, entries[1::2]), key=lambda pair: pair[0])
                entries = [value for pair in pairs for value in pair]
            start = ordered[0] if start is None else min(start, ordered[0])
            end = ordered[-1] if end is None else max(end, ordered[-1])
            indexes.append(
                (
                    channel,
                    _MESSAGE_INDEX_HEADER.pack(
                        Opcode.MESSAGE_INDEX, 2 + 4 + 8 * len(entries), channel, 8 * len(entries)
                    )
                    + struct.pack(f"<{len(entries)}Q", *entries),
                )
            )
            self._message_counts[channel] += len(entries) // 2
            self._index[channel] = []
        compressed = self._compress(data)
        chunk = _serialise(
            Chunk(
                compression=self._compression,
                data=compressed,
                message_start_time=start,
                message_end_time=end,
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            )
        )
        chunk_offset = self._offset
        index_offsets: dict[int, int] = {}
        offset = chunk_offset + len(chunk)
        for channel, index in indexes:
            index_offsets[channel] = offset
            offset += len(index)
        index_bytes = b"".join(index for _, index in indexes)
        self._chunk_index_file.write(
            _serialise(
                ChunkIndex(
                    message_start_time=start,
                    message_end_time=end,
                    chunk_start_offset=chunk_offset,
                    chunk_length=len(chunk),
                    message_index_offsets=index_offsets,
                    message_index_length=len(index_bytes),
                    compression=self._compression,
                    compressed_size=len(compressed),
                    uncompressed_size=len(data),
                )
            )
        )
        self._chunk_count += 1
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._write(chunk + index_bytes)

    def finish(self) -> None:
        """Write the last chunk, the data end, the summary section and the footer; close."""
        if self._finished:
            return
        self._finished = True
        try:
            self.flush()
            self._write(_serialise(DataEnd(data_section_crc=self._data_crc)))
            summary_start = self._offset
            summary_crc = 0
            offsets = []
            # the groups in the order of the spec's summary section; the chunk indexes come
            # from their spill file a block at a time
            groups = [
                (Opcode.SCHEMA, [_serialise(*self._schemas)]),
                (Opcode.CHANNEL, [_serialise(*self._channels)]),
                (Opcode.STATISTICS, [_serialise(self._statistics())]),
                (Opcode.CHUNK_INDEX, self._spilled_chunk_indexes()),
                (Opcode.METADATA_INDEX, [_serialise(*self._metadata_indexes)]),
            ]
            for opcode, blocks in groups:
                group_start = self._offset
                for block in blocks:
                    if block:
                        summary_crc = zlib.crc32(block, summary_crc)
                        self._write(block)
                if self._offset > group_start:
                    offsets.append(
                        SummaryOffset(
                            group_opcode=opcode,
                            group_start=group_start,
                            group_length=self._offset - group_start,
                        )
                    )
            summary_offset_start = self._offset
            summary_offsets = _serialise(*offsets)
            footer_prefix = struct.pack(
                "<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start
            )
            summary_crc = zlib.crc32(footer_prefix, zlib.crc32(summary_offsets, summary_crc))
            footer = _serialise(
                Footer(
                    summary_start=summary_start,
                    summary_offset_start=summary_offset_start,
                    summary_crc=summary_crc,
                )
            )
            self._write(summary_offsets + footer + MAGIC)
        finally:
            self._chunk_index_file.close()
            self._file.close()

    def _spilled_chunk_indexes(self):
        spill = self._chunk_index_file
        spill.flush()
        spill.seek(0)
        while block := spill.read(_COPY_BLOCK):
            yield block

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=sum(self._message_counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=self._chunk_count,
            message_start_time=self._start_time or 0,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._message_counts),
        )

    @property
    def message_count(self) -> int:
        """Messages added so far, written or still in the open chunk."""
        pending = sum(len(entries) for entries in self._index.values()) // 2
        return sum(self._message_counts.values()) + pending

    @property
    def closed(self) -> bool:
        return self._finished
