"""A crash-tolerant rosbag2 bag writer: ``BAG/BAG_0.mcap`` + ``BAG/metadata.yaml``, no rclpy.

The MCAP file has rosbag2's layout (profile ``ros2``, ``ros2msg`` schemas, ``cdr`` messages,
channel metadata ``offered_qos_profiles`` and ``topic_type_hash``, a ``rosbag2`` metadata record
with the serialized bag information), so rosbags, ``ros2 bag info/play`` and Foxglove open it.

Why not `mcap.writer.Writer` as is: it closes a chunk only when the chunk is full, so at 40 kB/s
a 1 MiB chunk would hold ~25 s of data in memory, all lost on SIGKILL. Here a chunk is closed
(written with its message indexes, then flushed to the kernel) every `chunk_interval` seconds or
`chunk_bytes`, whichever comes first; everything before the open chunk is complete on disk. The
records themselves are the `mcap` library's (`mcap.records`), except the message record, which
is packed directly (same bytes) because it is the hot path.

`BackgroundWriter` runs a `BagWriter` in its own thread behind a queue, so subscription
callbacks never touch the file system.
"""

from __future__ import annotations

import contextlib
import os
import queue
import struct
import threading
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from exo_ros.errors import ExoError
from exo_ros.recording.metadata import (
    FileStats,
    TopicInfo,
    bag_information,
    serialize_information,
    write_metadata,
)

MAGIC = b"\x89MCAP0\r\n"
PROFILE = "ros2"
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish


def _library() -> str:
    try:
        mcap_version = version("mcap")
    except PackageNotFoundError:  # pragma: no cover - the dependency is always installed
        mcap_version = "?"
    return f"exo_ros exo_record; mcap-python/{mcap_version}"


class BagError(ExoError, RuntimeError):
    """The bag cannot be created or written (exists already, disk full, ...)."""


def encode(*records: McapRecord) -> bytes:
    """Serialized MCAP records."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


def mcap_file_name(bag_dir: Path, index: int = 0) -> str:
    """rosbag2's storage file name: ``<bag name>_<index>.mcap``."""
    return f"{bag_dir.name}_{index}.mcap"


@dataclass
class McapState:
    """What the summary section is built from; filled by the writer or by a recovery scan."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    counts: dict[int, int] = field(default_factory=dict)
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0

    def count(self, channel_id: int, log_time: int) -> None:
        """Account one message in the statistics."""
        if self.message_count == 0 or log_time < self.start_ns:
            self.start_ns = log_time
        if log_time > self.end_ns:
            self.end_ns = log_time
        self.message_count += 1
        self.counts[channel_id] = self.counts.get(channel_id, 0) + 1

    def topic_infos(self) -> list[TopicInfo]:
        """The bag's topics as stored in the channels (for metadata.yaml)."""
        from exo_ros.recording.metadata import parse_qos_profiles

        out = []
        for channel in self.channels.values():
            schema = self.schemas.get(channel.schema_id)
            out.append(TopicInfo(
                name=channel.topic,
                msgtype=schema.name if schema is not None else "",
                msgdef=schema.data.decode("utf-8", "replace") if schema is not None else "",
                type_hash=channel.metadata.get("topic_type_hash", ""),
                qos=parse_qos_profiles(channel.metadata.get("offered_qos_profiles", "")),
                serialization_format=channel.message_encoding,
                schema_encoding=schema.encoding if schema is not None else "ros2msg"))
        return out

    def file_stats(self, path: str) -> FileStats:
        """Per-file numbers for metadata.yaml."""
        by_id = {c.id: c.topic for c in self.channels.values()}
        topic_counts: dict[str, int] = {}
        for cid, n in self.counts.items():
            name = by_id.get(cid)
            if name is not None:
                topic_counts[name] = topic_counts.get(name, 0) + n
        return FileStats(path, self.start_ns, self.end_ns, self.message_count, topic_counts)


def write_tail(out: IO[bytes], state: McapState, information: Mapping[str, Any]) -> None:
    """Finish an MCAP file at the current position: rosbag2 metadata, DataEnd, summary, footer.

    `out` must be positioned at the end of the data section (after the last complete record).
    """
    position = out.tell()
    meta = Metadata(name="rosbag2",
                    metadata={"serialized_metadata": serialize_information(information)})
    meta_bytes = encode(meta)
    metadata_indexes = [*state.metadata_indexes,
                        MetadataIndex(offset=position, length=len(meta_bytes), name="rosbag2")]
    out.write(meta_bytes)
    out.write(encode(DataEnd(data_section_crc=0)))
    summary_start = out.tell()
    builder = RecordBuilder()
    offsets: list[SummaryOffset] = []

    def group(opcode: int, records: list[McapRecord]) -> None:
        if not records:
            return
        start = builder.count
        for record in records:
            record.write(builder)
        offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                     group_length=builder.count - start))

    group(Opcode.SCHEMA, list(state.schemas.values()))
    group(Opcode.CHANNEL, list(state.channels.values()))
    group(Opcode.STATISTICS, [Statistics(
        attachment_count=len(state.attachment_indexes),
        channel_count=len(state.channels),
        channel_message_counts=dict(sorted(state.counts.items())),
        chunk_count=len(state.chunk_indexes),
        message_count=state.message_count,
        message_end_time=state.end_ns,
        message_start_time=state.start_ns,
        metadata_count=len(metadata_indexes),
        schema_count=len(state.schemas))])
    group(Opcode.CHUNK_INDEX, list(state.chunk_indexes))
    group(Opcode.ATTACHMENT_INDEX, list(state.attachment_indexes))
    group(Opcode.METADATA_INDEX, list(metadata_indexes))
    summary_offset_start = summary_start + builder.count
    for offset in offsets:
        offset.write(builder)
    summary = builder.end()
    crc = zlib.crc32(summary)
    crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start),
                     crc)
    out.write(summary)
    out.write(encode(Footer(summary_start=summary_start,
                            summary_offset_start=summary_offset_start, summary_crc=crc)))
    out.write(MAGIC)


@dataclass
class _OpenChunk:
    opened_at: float
    buf: bytearray = field(default_factory=bytearray)
    index: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    start_ns: int = 2**64 - 1
    end_ns: int = 0


class BagWriter:
    """Writes one bag directory; not thread-safe (use `BackgroundWriter` from callbacks).

    `metadata.yaml` is written at creation (provisional, no messages), again whenever a topic is
    added, and for good at `close`. A killed writer leaves complete chunks up to the last
    `chunk_interval` and a provisional metadata.yaml; `exo_record --recover BAG` finishes it.
    """

    def __init__(self, bag_dir: str | Path, *, custom_data: Mapping[str, str] | None = None,
                 chunk_interval: float = 0.25, chunk_bytes: int = 256 * 1024,
                 fsync_interval: float = 1.0, clock: Callable[[], float] = time.monotonic
                 ) -> None:
        self.bag_dir = Path(bag_dir)
        if self.bag_dir.exists():
            raise BagError(f"{self.bag_dir} exists already; choose a new --out directory")
        try:
            self.bag_dir.mkdir(parents=True)
        except OSError as exc:
            raise BagError(f"cannot create {self.bag_dir}: {exc.strerror or exc}") from None
        self.file_name = mcap_file_name(self.bag_dir)
        self.path = self.bag_dir / self.file_name
        self.custom_data: dict[str, str] = dict(custom_data or {})
        self.chunk_interval = chunk_interval
        self.chunk_bytes = chunk_bytes
        self.fsync_interval = fsync_interval
        self._clock = clock
        self._last_fsync = clock()
        self.state = McapState()
        self._topics: dict[str, int] = {}
        self._topic_infos: dict[int, TopicInfo] = {}
        self._schema_ids: dict[str, int] = {}
        self._chunk: _OpenChunk | None = None
        self.closed = False
        self._file = open(self.path, "xb")  # noqa: SIM115 - closed in close()/abort()
        self._file.write(MAGIC + encode(Header(profile=PROFILE, library=_library())))
        self._sync(force=True)
        self._write_metadata("recording")

    # ----- topics and data ------------------------------------------------------------------

    def channel_id(self, topic: str) -> int | None:
        """The channel of a topic already added, else None."""
        return self._topics.get(topic)

    def add_topic(self, info: TopicInfo) -> int:
        """Register a topic (schema + channel records, written at once); returns its channel."""
        if info.name in self._topics:
            return self._topics[info.name]
        schema_id = self._schema_ids.get(info.msgtype)
        records: list[McapRecord] = []
        if schema_id is None:
            schema_id = len(self.state.schemas) + 1
            schema = Schema(id=schema_id, name=info.msgtype, encoding=info.schema_encoding,
                            data=info.msgdef.encode("utf-8"))
            self.state.schemas[schema_id] = schema
            self._schema_ids[info.msgtype] = schema_id
            records.append(schema)
        channel_id = len(self.state.channels) + 1
        channel = Channel(id=channel_id, topic=info.name,
                          message_encoding=info.serialization_format, schema_id=schema_id,
                          metadata=info.channel_metadata())
        self.state.channels[channel_id] = channel
        self.state.counts.setdefault(channel_id, 0)
        records.append(channel)
        self._file.write(encode(*records))
        self._topics[info.name] = channel_id
        self._topic_infos[channel_id] = info
        self._sync(force=True)
        self._write_metadata("recording")
        return channel_id

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int = 0) -> None:
        """Store a file in the MCAP itself (Foxglove lists it), e.g. the patient file."""
        offset = self._file.tell()
        record = encode(Attachment(create_time=log_time, log_time=log_time, name=name,
                                   media_type=media_type, data=data))
        self._file.write(record)
        self.state.attachment_indexes.append(AttachmentIndex(
            offset=offset, length=len(record), log_time=log_time, create_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._sync(force=True)

    def write(self, channel_id: int, log_time: int, data: bytes | memoryview,
              publish_time: int | None = None, sequence: int = 0) -> None:
        """Append one serialized (CDR) message to the open chunk."""
        chunk = self._chunk
        if chunk is None:
            chunk = self._chunk = _OpenChunk(self._clock())
        buf = chunk.buf
        offset = len(buf)
        buf += _MESSAGE_HEADER.pack(Opcode.MESSAGE, 22 + len(data), channel_id,
                                    sequence & 0xFFFFFFFF, log_time,
                                    log_time if publish_time is None else publish_time)
        buf += data
        entries = chunk.index.get(channel_id)
        if entries is None:
            entries = chunk.index[channel_id] = []
        entries.append((log_time, offset))
        if log_time < chunk.start_ns:
            chunk.start_ns = log_time
        if log_time > chunk.end_ns:
            chunk.end_ns = log_time
        self.state.count(channel_id, log_time)
        if offset >= self.chunk_bytes:
            self._close_chunk()

    def seconds_to_flush(self) -> float | None:
        """Time left until the open chunk must be written, None if none is open."""
        if self._chunk is None:
            return None
        return max(0.0, self._chunk.opened_at + self.chunk_interval - self._clock())

    def tick(self) -> None:
        """Write the open chunk if it is older than `chunk_interval` (call often)."""
        if self._chunk is not None and self._clock() - self._chunk.opened_at >= \
                self.chunk_interval:
            self._close_chunk()

    def _close_chunk(self) -> None:
        chunk, self._chunk = self._chunk, None
        if chunk is None or not chunk.buf:
            return
        data = bytes(chunk.buf)
        start = self._file.tell()
        record = encode(Chunk(compression="", data=data, message_start_time=chunk.start_ns,
                              message_end_time=chunk.end_ns, uncompressed_crc=zlib.crc32(data),
                              uncompressed_size=len(data)))
        index_offsets: dict[int, int] = {}
        builder = RecordBuilder()
        index_start = start + len(record)
        for cid in sorted(chunk.index):
            index_offsets[cid] = index_start + builder.count
            MessageIndex(channel_id=cid, records=chunk.index[cid]).write(builder)
        indexes = builder.end()
        self._file.write(record)
        self._file.write(indexes)
        self.state.chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.start_ns, message_end_time=chunk.end_ns,
            chunk_start_offset=start, chunk_length=len(record),
            message_index_offsets=index_offsets, message_index_length=len(indexes),
            compression="", compressed_size=len(data), uncompressed_size=len(data)))
        self._sync()

    def _sync(self, force: bool = False) -> None:
        """Hand the bytes to the kernel (survives SIGKILL); fsync now and then (power loss)."""
        self._file.flush()
        now = self._clock()
        if force or now - self._last_fsync >= self.fsync_interval:
            with contextlib.suppress(OSError):
                os.fsync(self._file.fileno())
            self._last_fsync = now

    # ----- metadata and closing -------------------------------------------------------------

    def information(self, state: str) -> dict[str, Any]:
        """The bag information (metadata.yaml content) as of now."""
        custom = dict(self.custom_data)
        custom["exo_ros.state"] = state
        return bag_information([self.state.file_stats(self.file_name)],
                               [self._topic_infos[c] for c in sorted(self._topic_infos)], custom)

    def _write_metadata(self, state: str) -> None:
        write_metadata(self.bag_dir, self.information(state))

    def close(self) -> None:
        """Write the last chunk, the summary and the final metadata.yaml."""
        if self.closed:
            return
        self._close_chunk()
        write_tail(self._file, self.state, self.information("closed"))
        self._file.flush()
        with contextlib.suppress(OSError):
            os.fsync(self._file.fileno())
        self._file.close()
        self.closed = True
        self._write_metadata("closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """`close` also when the block raised: what was written is valid data, so the bag gets
        its tail and final metadata rather than waiting for a recover.
        """
        self.close()

    def abort(self) -> None:
        """Close the file as a crash would leave it (tests; the open chunk is lost)."""
        if not self.closed:
            self._file.close()
            self.closed = True


@dataclass
class WriterStats:
    """Counters of a `BackgroundWriter` (read from any thread; approximate while running)."""

    queued: int = 0
    written: int = 0
    dropped: int = 0
    max_backlog: int = 0


_STOP = object()


class BackgroundWriter:
    """A `BagWriter` in its own thread: callbacks call `write`, which only enqueues.

    Topics are registered through the same FIFO queue, so a topic's schema and channel always
    precede its first message. When the backlog exceeds `max_backlog` messages (the disk stalls)
    new messages are dropped and counted rather than exhausting memory.
    """

    def __init__(self, writer: BagWriter, *, max_backlog: int = 500_000,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        self.writer = writer
        self.max_backlog = max_backlog
        self.stats = WriterStats()
        self.error: BaseException | None = None
        self._on_error = on_error
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._topics: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="exo_record-writer", daemon=True)
        self._thread.start()

    def add_topic(self, info: TopicInfo) -> None:
        """Register a topic (before its first `write`)."""
        self._queue.put(info)

    def write(self, topic: str, log_time: int, data: bytes, publish_time: int = 0,
              sequence: int = 0) -> None:
        """Enqueue one serialized message (cheap; called from the subscription callbacks)."""
        stats = self.stats
        backlog = stats.queued - stats.written
        if backlog >= self.max_backlog or self.error is not None:
            stats.dropped += 1
            return
        stats.queued += 1
        self._queue.put((topic, log_time, data, publish_time or log_time, sequence))

    def close(self, timeout: float = 30.0) -> None:
        """Drain the queue, close the bag; re-raise a writer-thread error."""
        self._queue.put(_STOP)
        self._thread.join(timeout)
        if self._thread.is_alive():
            raise BagError(f"writer did not finish within {timeout:g} s")
        if self.error is not None:
            raise BagError(f"writing {self.writer.path} failed: {self.error}") from self.error

    def __enter__(self) -> BackgroundWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        """`close` on every way out of the block: the queue drained, the bag closed."""
        self.close()

    def _run(self) -> None:
        writer = self.writer
        get = self._queue.get
        stats = self.stats
        try:
            while True:
                wait = writer.seconds_to_flush()
                try:
                    item = get(timeout=0.5 if wait is None else max(wait, 0.001))
                except queue.Empty:
                    writer.tick()
                    continue
                if item is _STOP:
                    break
                if isinstance(item, TopicInfo):
                    self._topics[item.name] = writer.add_topic(item)
                else:
                    topic, log_time, data, publish_time, sequence = item
                    writer.write(self._topics[topic], log_time, data, publish_time, sequence)
                    stats.written += 1
                    backlog = stats.queued - stats.written
                    if backlog > stats.max_backlog:
                        stats.max_backlog = backlog
                writer.tick()
            writer.close()
        except BaseException as exc:  # reported to the node, never lost
            self.error = exc
            with contextlib.suppress(Exception):
                writer.abort()
            if self._on_error is not None:
                self._on_error(exc)
