"""
MCAP files with checksums: written here with every CRC, checked before reading.

The rosbags MCAP writer leaves every checksum at 0, so a damaged file reads without a word.
``McapFileWriter`` writes one MCAP file with chunk, data-section and summary CRCs in the layout
rosbags and ros2 bag read (profile ``ros2``, ros2msg schemas, ``offered_qos_profiles`` channel
metadata, the ``rosbag2`` metadata record, chunk indexes and statistics in the summary);
``ChecksummedMcapStorage`` is the rosbags storage plugin built on it (the ``StorageWriter``
protocol of ``rosbags.rosbag2.writer``), and the recorder writes its segments with it.

``verify_mcap(path)`` checks a file's structure and, where they are not 0, its data-section
and summary CRCs (one pass over the file at about 2 GB/s); rosbags checks each chunk's CRC as it
decompresses it. Together every byte that can change what is read is covered.
"""

from dataclasses import dataclass
from pathlib import Path
import struct
from typing import IO, Mapping, NamedTuple
import zlib

from rosbags.interfaces import Connection, MessageDefinitionFormat
import zstandard

MAGIC = b'\x89MCAP0\r\n'
PROFILE = 'ros2'
LIBRARY = 'riss_kfpci'
CHUNK_SIZE_BYTES = 1024 * 1024
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_STATISTICS = 0x06, 0x07, 0x08, 0x0B
_OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
_RECORD = struct.Struct('<BQ')           # opcode, record length
_MESSAGE = struct.Struct('<BQHIQQ')      # record head, channel, sequence, log and publish time
_CHUNK_HEAD = struct.Struct('<QQQI')     # start and end time, uncompressed size and crc
_FOOTER = struct.Struct('<BQQQI')        # opcode, length (20), summary start, offsets, crc
_DATA_END = struct.Struct('<BQI')        # opcode, length (4), data section crc
_READ_BLOCK_BYTES = 1 << 20


class McapDamageError(ValueError):
    """An MCAP file is truncated, malformed or fails its checksum."""


@dataclass(frozen=True)
class McapCheck:
    """What ``verify_mcap`` checked."""

    path: Path
    size_bytes: int
    data_crc_checked: bool
    summary_crc_checked: bool


def _crc_of_range(stream: IO[bytes], start: int, end: int) -> int:
    stream.seek(start)
    crc, remaining = 0, end - start
    while remaining > 0:
        block = stream.read(min(remaining, _READ_BLOCK_BYTES))
        if not block:
            raise McapDamageError('truncated')
        crc = zlib.crc32(block, crc)
        remaining -= len(block)
    return crc


def verify_mcap(path: Path | str) -> McapCheck:
    """
    Check an MCAP file's magic, footer and (where written) data-section and summary CRCs.

    :raises McapDamageError: naming what is wrong.
    :raises OSError: the file cannot be read.
    """
    path = Path(path)
    with open(path, 'rb') as stream:
        size = stream.seek(0, 2)
        if size < 2 * len(MAGIC) + _FOOTER.size:
            raise McapDamageError(f'{path}: {size} bytes is too short for an MCAP file')
        stream.seek(0)
        if stream.read(len(MAGIC)) != MAGIC:
            raise McapDamageError(f'{path}: not an MCAP file (bad magic)')
        footer_start = size - len(MAGIC) - _FOOTER.size
        stream.seek(footer_start)
        tail = stream.read()
        opcode, length, summary_start, _, summary_crc = _FOOTER.unpack_from(tail)
        if tail[_FOOTER.size:] != MAGIC or opcode != _OP_FOOTER or length != 20:
            raise McapDamageError(f'{path}: no MCAP footer at the end (truncated file?)')
        if summary_start and not len(MAGIC) < summary_start <= footer_start:
            raise McapDamageError(f'{path}: footer points outside the file')
        summary_crc_checked = summary_crc != 0
        if summary_crc_checked:
            crc = _crc_of_range(stream, summary_start or footer_start, size - len(MAGIC) - 4)
            if crc != summary_crc:
                raise McapDamageError(f'{path}: summary checksum mismatch (damaged index)')
        data_end = (summary_start or footer_start) - _DATA_END.size
        stream.seek(data_end)
        opcode, length, data_crc = _DATA_END.unpack(stream.read(_DATA_END.size))
        data_crc_checked = opcode == _OP_DATA_END and length == 4 and data_crc != 0
        if data_crc_checked and _crc_of_range(stream, 0, data_end) != data_crc:
            raise McapDamageError(f'{path}: data checksum mismatch (damaged messages)')
    return McapCheck(path, size, data_crc_checked, summary_crc_checked)


def _string(text: str) -> bytes:
    data = text.encode()
    return _U32.pack(len(data)) + data


def _string_map(values: Mapping[str, str]) -> bytes:
    body = b''.join(_string(key) + _string(value) for key, value in values.items())
    return _U32.pack(len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return _RECORD.pack(opcode, len(body)) + body


class ChunkInfo(NamedTuple):
    """Where a chunk and its message indexes lie in a file: what its chunk index says."""

    start_ns: int
    end_ns: int
    offset: int                                  # of the chunk record
    length: int                                  # of the chunk record
    index_offsets: tuple[tuple[int, int], ...]   # (channel id, offset of its message index)
    index_length: int                            # of the message index records after it
    compression: str
    compressed_size: int
    uncompressed_size: int

    def moved(self, shift: int) -> 'ChunkInfo':
        """The same chunk ``shift`` bytes further into a file."""
        return self._replace(offset=self.offset + shift, index_offsets=tuple(
            (channel_id, offset + shift) for channel_id, offset in self.index_offsets))

    def record(self) -> bytes:
        """The ChunkIndex record."""
        offsets = b''.join(_U16.pack(c) + _U64.pack(o) for c, o in self.index_offsets)
        return _record(_OP_CHUNK_INDEX, (
            _U64.pack(self.start_ns) + _U64.pack(self.end_ns) + _U64.pack(self.offset)
            + _U64.pack(self.length) + _U32.pack(len(offsets)) + offsets
            + _U64.pack(self.index_length) + _string(self.compression)
            + _U64.pack(self.compressed_size) + _U64.pack(self.uncompressed_size)))


@dataclass(frozen=True)
class McapContents:
    """What a finished McapFileWriter wrote: enough to copy its chunks into another file."""

    path: Path
    chunks: tuple[ChunkInfo, ...]
    channel_counts: dict[int, int]
    message_count: int
    start_ns: int
    end_ns: int


class McapFileWriter:
    """
    One ros2-profile MCAP file with chunk, data-section and summary checksums.

    A lean writer for the messages of this package (a few struct packs per message; the
    official ``mcap`` writer costs about five times as much per message): schemas and channels
    are registered as they come and repeated in the summary with the chunk indexes and
    statistics, as rosbags and ros2 bag read them. ``copy_chunks`` appends the chunks of
    another file written here as they are (the recorder merges its files so). Raises OSError
    from the file system.

    :param compress: zstd chunk compression (else none).
    """

    def __init__(self, path: Path, compress: bool) -> None:
        self.path = path
        self._stream = open(path, 'xb')
        self._compressor = zstandard.ZstdCompressor() if compress else None
        self._offset = 0
        self._data_crc = 0
        self._schemas: dict[str, int] = {}
        self._schema_records: list[bytes] = []
        self._channel_records: list[bytes] = []
        self._chunks: list[ChunkInfo] = []
        self.channel_counts: dict[int, int] = {}
        self.message_count = 0
        self.start_ns: int | None = None
        self.end_ns = 0
        self._new_chunk()
        self._emit(MAGIC + _record(_OP_HEADER, _string(PROFILE) + _string(LIBRARY)))

    def _emit(self, data: bytes) -> None:
        """Write to the data section (counted in its checksum)."""
        self._stream.write(data)
        self._offset += len(data)
        self._data_crc = zlib.crc32(data, self._data_crc)

    def _new_chunk(self) -> None:
        self._chunk = bytearray()
        self._chunk_index: dict[int, list[int]] = {}  # channel -> [log time, offset, ...]
        self._chunk_start_ns = self._chunk_end_ns = -1

    def _span(self, start_ns: int, end_ns: int) -> None:
        self.start_ns = start_ns if self.start_ns is None else min(self.start_ns, start_ns)
        self.end_ns = max(self.end_ns, end_ns)

    def add_schema(self, msgtype: str, encoding: str, definition: str) -> int:
        """Register a message type (``ros2msg`` or ``ros2idl``) once; its schema id."""
        schema_id = self._schemas.get(msgtype)
        if schema_id is None:
            schema_id = self._schemas[msgtype] = len(self._schemas) + 1
            data = definition.encode()
            record = _record(_OP_SCHEMA, _U16.pack(schema_id) + _string(msgtype)
                             + _string(encoding) + _U32.pack(len(data)) + data)
            self._schema_records.append(record)
            self._chunk += record
        return schema_id

    def add_channel(self, topic: str, schema_id: int, offered_qos_profiles: str,
                    serialization_format: str = 'cdr') -> int:
        """Register a topic; its channel id (1, 2, ... in the order of registration)."""
        channel_id = len(self._channel_records) + 1
        record = _record(_OP_CHANNEL, _U16.pack(channel_id) + _U16.pack(schema_id)
                         + _string(topic) + _string(serialization_format)
                         + _string_map({'offered_qos_profiles': offered_qos_profiles}))
        self._channel_records.append(record)
        self.channel_counts[channel_id] = 0
        self._chunk += record
        return channel_id

    def write(self, channel_id: int, log_time_ns: int, data: bytes | memoryview) -> None:
        """Add one serialized message (log time = publish time)."""
        chunk = self._chunk
        offset = len(chunk)
        chunk += _MESSAGE.pack(_OP_MESSAGE, 22 + len(data), channel_id, 0, log_time_ns,
                               log_time_ns)
        chunk += data
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index += (log_time_ns, offset)
        if self._chunk_start_ns < 0 or log_time_ns < self._chunk_start_ns:
            self._chunk_start_ns = log_time_ns
        if log_time_ns > self._chunk_end_ns:
            self._chunk_end_ns = log_time_ns
        self.channel_counts[channel_id] += 1
        self.message_count += 1
        if len(chunk) >= CHUNK_SIZE_BYTES:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Write the pending chunk and its message indexes; remember its chunk index."""
        if not self._chunk_index:
            return  # no message: its schemas and channels are in the summary
        raw = bytes(self._chunk)
        compression, data = ('zstd', self._compressor.compress(raw)) if self._compressor \
            else ('', raw)
        chunk_start = self._offset
        body = (_CHUNK_HEAD.pack(self._chunk_start_ns, self._chunk_end_ns, len(raw),
                                 zlib.crc32(raw))
                + _string(compression) + _U64.pack(len(data)))
        self._emit(_RECORD.pack(_OP_CHUNK, len(body) + len(data)) + body)
        self._emit(data)
        chunk_length = self._offset - chunk_start
        offsets = []
        for channel_id, entries in self._chunk_index.items():
            offsets.append((channel_id, self._offset))
            pairs = struct.pack(f'<{len(entries)}Q', *entries)
            self._emit(_record(_OP_MESSAGE_INDEX,
                               _U16.pack(channel_id) + _U32.pack(len(pairs)) + pairs))
        self._chunks.append(ChunkInfo(
            self._chunk_start_ns, self._chunk_end_ns, chunk_start, chunk_length,
            tuple(offsets), self._offset - chunk_start - chunk_length, compression, len(data),
            len(raw)))
        self._span(self._chunk_start_ns, self._chunk_end_ns)
        self._new_chunk()

    def copy_chunks(self, source: McapContents) -> None:
        """
        Append the chunks (with their message indexes) of a file written here, byte for byte.

        Its channels must be this file's (the same ids, registered here in the same order).
        """
        self._close_chunk()
        with open(source.path, 'rb') as stream:
            for chunk in source.chunks:
                stream.seek(chunk.offset)
                size = chunk.length + chunk.index_length
                data = stream.read(size)
                if len(data) != size:
                    raise McapDamageError(f'{source.path}: truncated chunk')
                self._chunks.append(chunk.moved(self._offset - chunk.offset))
                self._emit(data)
        for channel_id, count in source.channel_counts.items():
            self.channel_counts[channel_id] = self.channel_counts.get(channel_id, 0) + count
        self.message_count += source.message_count
        if source.message_count:
            self._span(source.start_ns, source.end_ns)

    def finish(self, metadata: Mapping[str, str] | None = None) -> McapContents:
        """Write the last chunk, a ``rosbag2`` metadata record, the summary, footer; close."""
        try:
            self._close_chunk()
            groups: list[tuple[int, list[bytes]]] = [
                (_OP_SCHEMA, self._schema_records), (_OP_CHANNEL, self._channel_records)]
            if metadata is not None:
                record = _record(_OP_METADATA, _string('rosbag2') + _string_map(metadata))
                groups.append((_OP_METADATA_INDEX, [_record(_OP_METADATA_INDEX, (
                    _U64.pack(self._offset) + _U64.pack(len(record)) + _string('rosbag2')))]))
                self._emit(record)
            counts = b''.join(_U16.pack(c) + _U64.pack(n)
                              for c, n in sorted(self.channel_counts.items()))
            groups.append((_OP_STATISTICS, [_record(_OP_STATISTICS, (
                _U64.pack(self.message_count) + _U16.pack(len(self._schema_records))
                + _U32.pack(len(self._channel_records)) + _U32.pack(0)
                + _U32.pack(0 if metadata is None else 1) + _U32.pack(len(self._chunks))
                + _U64.pack(self.start_ns or 0) + _U64.pack(self.end_ns)
                + _U32.pack(len(counts)) + counts))]))
            groups.append((_OP_CHUNK_INDEX, [chunk.record() for chunk in self._chunks]))
            self._emit(_record(_OP_DATA_END, _U32.pack(self._data_crc)))
            summary_start = self._offset
            summary = b''
            offsets = b''
            for opcode, records in groups:
                if records:
                    group = b''.join(records)
                    offsets += _record(_OP_SUMMARY_OFFSET, bytes((opcode,)) + _U64.pack(
                        summary_start + len(summary)) + _U64.pack(len(group)))
                    summary += group
            footer_head = _FOOTER.pack(_OP_FOOTER, 20, summary_start,
                                       summary_start + len(summary), 0)[:-4]
            summary += offsets + footer_head
            self._stream.write(summary + _U32.pack(zlib.crc32(summary)) + MAGIC)
            self._stream.flush()
        finally:
            self._stream.close()
        return McapContents(self.path, tuple(self._chunks), dict(self.channel_counts),
                            self.message_count, self.start_ns or 0, self.end_ns)

    def abort(self) -> None:
        """Close without a summary (the file is incomplete: remove it)."""
        self._stream.close()


def schema_encoding(connection: Connection) -> str:
    """The MCAP schema encoding of a rosbags connection's message definition."""
    return 'ros2idl' if connection.msgdef.format == MessageDefinitionFormat.IDL else 'ros2msg'


class ChecksummedMcapStorage:
    """
    The rosbags MCAP storage writer, with checksums (a rosbags ``StorageWriter``).

    :param path: the bag folder; the file is ``<folder>/<folder name>.mcap`` as rosbags names it.
    :param compression: rosbags' CompressionMode; STORAGE compresses chunks with zstd.
    """

    def __init__(self, path: Path, compression: object) -> None:
        self.path = path / f'{path.name}.mcap'
        self._file = McapFileWriter(self.path, getattr(compression, 'name', '') == 'STORAGE')
        self._channels: dict[int, int] = {}
        self._schemas: dict[str, int] = {}

    def add_msgtype(self, connection: Connection) -> None:
        """Register the message type of a connection."""
        self._schemas[connection.msgtype] = self._file.add_schema(
            connection.msgtype, schema_encoding(connection), connection.msgdef.data)

    def add_connection(self, connection: Connection, offered_qos_profiles: str) -> None:
        """Register a connection (topic) with its serialized QoS profiles."""
        serialization = getattr(connection.ext, 'serialization_format', 'cdr')
        self._channels[connection.id] = self._file.add_channel(
            connection.topic, self._schemas[connection.msgtype], offered_qos_profiles,
            serialization)

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Write one serialized message."""
        self._file.write(self._channels[connection.id], timestamp, data)

    def close(self, version: int, metadata: str) -> None:
        """Finish the file; ``metadata`` is the bag's serialized metadata (as rosbags writes)."""
        del version
        self._file.finish({'serialized_metadata': metadata})

    def abort(self) -> None:
        """Close after an error."""
        self._file.abort()
