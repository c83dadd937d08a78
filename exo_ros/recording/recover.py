"""Finish a bag whose recorder died: rebuild the MCAP summary/footer and metadata.yaml in place.

A recorder killed with SIGKILL (or a power cut) leaves its MCAP file without the summary and
footer, often with a half-written record at the end, and metadata.yaml provisional or missing.
`recover_bag` scans the data section record by record, keeps every complete record (a chunk
counts only if its length and CRC check out), cuts the file after the last one, regenerates the
message indexes of the last chunk if they were cut off, and appends a fresh summary and footer.
It works for bags of ``exo_record`` and of ``ros2 bag record -s mcap`` (chunked or not,
uncompressed, lz4 or zstd chunks). A file that is already complete is left untouched; only a
missing or provisional metadata.yaml is then rewritten from its summary.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
)

from exo_ros.errors import ExoError
from exo_ros.recording.bag import MAGIC, PROFILE, McapState, _library, encode, write_tail
from exo_ros.recording.metadata import bag_information, read_metadata, write_metadata

_RECORD = struct.Struct("<BQ")
_CHUNK_HEADER = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_VALID_OPCODES = set(range(0x01, 0x10))


class RecoveryError(ExoError, RuntimeError):
    """Nothing can be recovered (not an MCAP file, no header, ...)."""


@dataclass
class FileRecovery:
    """What happened to one storage file."""

    path: Path
    was_complete: bool
    messages: int
    chunks: int
    dropped_bytes: int = 0
    rebuilt_indexes: bool = False


@dataclass
class RecoveryReport:
    """The outcome of `recover_bag`."""

    bag: Path
    files: list[FileRecovery] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """Messages in the recovered bag."""
        return sum(f.messages for f in self.files)

    def summary(self) -> str:
        """One line per file, for the command line."""
        lines = []
        for f in self.files:
            what = ("complete, left as is" if f.was_complete else
                    f"recovered: cut {f.dropped_bytes} trailing bytes"
                    + (", rebuilt the last chunk's message index" if f.rebuilt_indexes else ""))
            lines.append(f"{f.path.name}: {what}; {f.messages} messages in {f.chunks} chunks")
        lines.append(", ".join(f"{t}: {n}" for t, n in sorted(self.topics.items())))
        return "\n".join(lines)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            # import-not-found: the standard library's from Python 3.14 (mypy checks for 3.10)
            from compression import zstd  # type: ignore[import-not-found]
        except ImportError:
            from backports import zstd
        return zstd.decompress(data)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise RecoveryError(f"unsupported chunk compression {compression!r}")


def mcap_is_complete(path: Path) -> bool:
    """Whether the file ends with a footer and the closing magic (a writer closed it)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, 2)
            size = f.tell()
            if size < 8 + 9 + 20 + 8 + 8:
                return False
            f.seek(size - 8 - 29)
            tail = f.read()
    except OSError:
        return False
    return tail[-8:] == MAGIC and tail[0] == Opcode.FOOTER


@dataclass
class _PendingChunk:
    start: int
    end: int
    start_ns: int
    end_ns: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    entries: dict[int, list[tuple[int, int]]]
    index_offsets: dict[int, int] = field(default_factory=dict)
    index_end: int = 0


class _Scan:
    """One pass over the data section, collecting what the summary needs."""

    def __init__(self, data: mmap.mmap | bytes) -> None:
        self.data = data
        self.state = McapState()
        self.good_end = 0
        self.pending: _PendingChunk | None = None
        self.regenerate: _PendingChunk | None = None

    def run(self) -> None:
        data = self.data
        size = len(data)
        if size < 8 or data[:8] != MAGIC:
            raise RecoveryError("not an MCAP file (bad magic)")
        pos = 8
        if size < pos + 9 or data[pos] != Opcode.HEADER:
            raise RecoveryError("no MCAP header record")
        self.good_end = pos
        while pos + 9 <= size:
            opcode, length = _RECORD.unpack_from(data, pos)
            body = pos + 9
            end = body + length
            if opcode not in _VALID_OPCODES or end > size:
                break  # a half-written record, or garbage after a crash
            if opcode == Opcode.DATA_END:
                break
            if opcode == Opcode.MESSAGE_INDEX and self.pending is not None:
                (cid,) = struct.unpack_from("<H", data, body)
                self.pending.index_offsets[cid] = pos
                self.pending.index_end = end
                self.good_end = end
                pos = end
                continue
            self._finish_pending()
            if opcode == Opcode.CHUNK:
                if not self._chunk(pos, body, end):
                    break
            else:
                self._record(opcode, pos, bytes(data[body:end]))
            self.good_end = end
            pos = end
        self._finish_pending(last=True)

    def _finish_pending(self, last: bool = False) -> None:
        chunk, self.pending = self.pending, None
        if chunk is None:
            return
        complete = set(chunk.entries) <= set(chunk.index_offsets)
        if not complete and last:
            # The kill hit while the message indexes were written: cut after the chunk and
            # write them anew from the chunk's content.
            self.good_end = chunk.end
            chunk.index_offsets = {}
            self.regenerate = chunk
            return
        self.state.chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.start_ns, message_end_time=chunk.end_ns,
            chunk_start_offset=chunk.start, chunk_length=chunk.end - chunk.start,
            message_index_offsets=dict(sorted(chunk.index_offsets.items())),
            message_index_length=max(0, chunk.index_end - chunk.end) if chunk.index_offsets
            else 0,
            compression=chunk.compression, compressed_size=chunk.compressed_size,
            uncompressed_size=chunk.uncompressed_size))

    def _chunk(self, pos: int, body: int, end: int) -> bool:
        data = self.data
        if end - body < 28 + 4 + 8:
            return False
        start_ns, end_ns, usize, crc = _CHUNK_HEADER.unpack_from(data, body)
        (clen,) = struct.unpack_from("<I", data, body + 28)
        compression = bytes(data[body + 32:body + 32 + clen]).decode("utf-8", "replace")
        (dsize,) = struct.unpack_from("<Q", data, body + 32 + clen)
        dstart = body + 32 + clen + 8
        if dstart + dsize > end:
            return False
        try:
            raw = _decompress(compression, bytes(data[dstart:dstart + dsize]), usize)
        except RecoveryError:
            raise
        except Exception:  # a corrupt chunk ends the usable data
            return False
        if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
            return False
        entries: dict[int, list[tuple[int, int]]] = {}
        inner = 0
        messages: list[tuple[int, int]] = []
        while inner + 9 <= len(raw):
            opcode, length = _RECORD.unpack_from(raw, inner)
            rbody = inner + 9
            rend = rbody + length
            if rend > len(raw):
                return False
            if opcode == Opcode.MESSAGE:
                cid, _seq, log_time = struct.unpack_from("<HIQ", raw, rbody)
                entries.setdefault(cid, []).append((log_time, inner))
                messages.append((cid, log_time))
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                self._record(opcode, -1, raw[rbody:rend])
            inner = rend
        for cid, log_time in messages:
            self.state.count(cid, log_time)
        self.pending = _PendingChunk(pos, end, start_ns, end_ns, compression, dsize, usize,
                                     entries)
        return True

    def _record(self, opcode: int, pos: int, body: bytes) -> None:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            schema = Schema.read(stream)
            if schema.id:
                self.state.schemas.setdefault(schema.id, schema)
        elif opcode == Opcode.CHANNEL:
            channel = Channel.read(stream)
            self.state.channels.setdefault(channel.id, channel)
            self.state.counts.setdefault(channel.id, 0)
        elif opcode == Opcode.MESSAGE:
            cid, _seq, log_time = struct.unpack_from("<HIQ", body, 0)
            self.state.count(cid, log_time)
        elif opcode == Opcode.ATTACHMENT:
            att = Attachment.read(stream)
            self.state.attachment_indexes.append(AttachmentIndex(
                offset=pos, length=9 + len(body), log_time=att.log_time,
                create_time=att.create_time, data_size=len(att.data), name=att.name,
                media_type=att.media_type))
        elif opcode == Opcode.METADATA:
            meta = Metadata.read(stream)
            if meta.name != "rosbag2":  # ours is rewritten with the recovered numbers
                self.state.metadata_indexes.append(MetadataIndex(offset=pos,
                                                                 length=9 + len(body),
                                                                 name=meta.name))


def _regenerated_indexes(chunk: _PendingChunk, at: int) -> tuple[bytes, dict[int, int]]:
    builder = RecordBuilder()
    offsets = {}
    for cid in sorted(chunk.entries):
        offsets[cid] = at + builder.count
        MessageIndex(channel_id=cid, records=chunk.entries[cid]).write(builder)
    return builder.end(), offsets


def _storage_files(bag: Path, info: dict[str, Any] | None) -> list[Path]:
    if bag.is_file():
        return [bag]
    if info is not None:
        named = [bag / Path(p).name for p in info.get("relative_file_paths") or []]
        if named and all(p.exists() for p in named):
            return named
    files = sorted(bag.glob("*.mcap"), key=lambda p: (len(p.name), p.name))
    if not files:
        raise RecoveryError(f"{bag}: no .mcap file to recover")
    return files


def _summary_state(path: Path) -> McapState:
    """The state of a complete file, from its summary (no rewrite)."""
    from mcap.reader import make_reader

    state = McapState()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        raise RecoveryError(f"{path}: complete file without summary")
    state.schemas = dict(summary.schemas)
    state.channels = dict(summary.channels)
    state.chunk_indexes = list(summary.chunk_indexes)
    if summary.statistics is not None:
        st = summary.statistics
        state.counts = dict(st.channel_message_counts)
        state.message_count = st.message_count
        state.start_ns, state.end_ns = st.message_start_time, st.message_end_time
    return state


def recover_bag(bag: str | Path) -> RecoveryReport:
    """Make a bag directory (or a lone .mcap file) readable again; see the module docstring."""
    bag = Path(bag)
    if not bag.exists():
        raise RecoveryError(f"{bag}: no such bag")
    bag_dir = bag.parent if bag.is_file() else bag
    old = read_metadata(bag_dir)
    report = RecoveryReport(bag=bag_dir)
    states: list[tuple[Path, McapState]] = []
    changed = False
    for path in _storage_files(bag, old):
        if mcap_is_complete(path):
            state = _summary_state(path)
            report.files.append(FileRecovery(path, True, state.message_count,
                                             len(state.chunk_indexes)))
            states.append((path, state))
            continue
        changed = True
        with open(path, "r+b") as f:
            size = f.seek(0, 2)
            if size == 0:
                raise RecoveryError(f"{path}: empty file")
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as data:
                scan = _Scan(data)
                scan.run()
            state = scan.state
            dropped = size - scan.good_end
            f.truncate(scan.good_end)
            f.seek(scan.good_end)
            if scan.good_end == len(MAGIC):  # even the header record was cut: write one
                f.write(encode(Header(profile=PROFILE, library=_library())))
                scan.good_end = f.tell()
            chunk = scan.regenerate
            if chunk is not None:
                indexes, offsets = _regenerated_indexes(chunk, scan.good_end)
                f.write(indexes)
                state.chunk_indexes.append(ChunkIndex(
                    message_start_time=chunk.start_ns, message_end_time=chunk.end_ns,
                    chunk_start_offset=chunk.start, chunk_length=chunk.end - chunk.start,
                    message_index_offsets=offsets, message_index_length=len(indexes),
                    compression=chunk.compression, compressed_size=chunk.compressed_size,
                    uncompressed_size=chunk.uncompressed_size))
            custom = dict((old or {}).get("custom_data") or {})
            custom["exo_ros.state"] = "recovered"
            info = bag_information([state.file_stats(path.name)], state.topic_infos(), custom)
            write_tail(f, state, info)
            f.flush()
        report.files.append(FileRecovery(path, False, state.message_count,
                                         len(state.chunk_indexes), dropped,
                                         chunk is not None))
        states.append((path, state))
    provisional = old is None or (old.get("custom_data") or {}).get("exo_ros.state") == \
        "recording"
    topics: dict[str, Any] = {}
    for _, state in states:
        for t in state.topic_infos():
            topics.setdefault(t.name, t)
    files = [state.file_stats(path.name) for path, state in states]
    for fs in files:
        for name, n in fs.topic_counts.items():
            report.topics[name] = report.topics.get(name, 0) + n
    lone_file = bag.is_file() and old is None
    if (changed or provisional) and not lone_file:
        custom = dict((old or {}).get("custom_data") or {})
        custom["exo_ros.state"] = "recovered"
        write_metadata(bag_dir, bag_information(files, topics.values(), custom))
    return report
