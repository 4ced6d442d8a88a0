"""Low-level MCAP container: a flush-friendly writer and a damage-tolerant reader.

Why not ``mcap.writer.Writer`` / ``mcap.reader``: the python writer keeps schemas and channels
inside the first chunk (a damaged first chunk makes every later one undecodable), and the
python readers return 0 messages from a truncated file (docs/acquisition.md §5).  Here

* :class:`McapFileWriter` writes schemas, channels, metadata and attachments as top-level records
  of the data section (outside chunks), closes a chunk on demand (:meth:`McapFileWriter.flush`,
  optional ``os.fsync``), writes a message index after every chunk and a full summary
  (schemas, channels, statistics, chunk/attachment/metadata indexes, summary offsets) on
  :meth:`McapFileWriter.finish`.  Files are valid MCAP for ``mcap.reader.make_reader`` and
  ``@mcap/core``.  Records are serialised with :mod:`mcap.records`.
* :class:`McapScan` walks the records of any MCAP file in file order with bounds checks on every
  length field (a bogus length never allocates), checks chunk CRCs, skips a damaged chunk and
  re-synchronises on the next valid chunk header, stops cleanly at a truncated record and reports
  what was lost in :attr:`McapScan.problems`.
* :func:`recover_mcap` copies every intact record of a damaged file into a new, indexed file.

This module needs mcap (records) and zstandard/lz4 but not python-can.
"""

from __future__ import annotations

import io
import json
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Final

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from hisrig.errors import RecordingFormatError
from hisrig.io.frames import FRAMES_TOPIC

MAGIC: Final = b"\x89MCAP0\r\n"
_U64 = struct.Struct("<Q")
_U16 = struct.Struct("<H")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")
_MSG_HEAD = struct.Struct("<BQHIQQ")  # record opcode + length, then the message fields
_CHUNK_SLACK: Final = 1 << 20
"""Room beyond ``chunk_size`` in the chunk buffer: the message that crosses the size still fits."""
MAX_UNCOMPRESSED_CHUNK: Final = 1 << 31
"""Largest uncompressed chunk size accepted when reading [bytes] (a bogus size is damage)."""

_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


def _compress(data: bytes | bytearray | memoryview, compression: str, level: int) -> bytes | bytearray | memoryview:
    """Compress a chunk; zstd and lz4 release the GIL while they work (no copy of ``data``)."""
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=level).compress(data)
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.compress(data))
    if compression == "":
        return data
    raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or ''")


def _decompress_prefix(data: bytes | memoryview, compression: str) -> bytes:
    """What a cut-off compressed chunk decompresses to (its first bytes; a stream decoder)."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompressobj().decompress(bytes(data)))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.LZ4FrameDecompressor().decompress(bytes(data)))
    raise RecordingFormatError(f"chunk compression {compression!r} is not supported")


def _complete_records(raw: bytes) -> tuple[int, int | None]:
    """Length of the leading complete records of ``raw`` and the log time of its last message."""
    pos, n, last = 0, len(raw), None
    while pos + 9 <= n:
        op, length = _REC.unpack_from(raw, pos)
        end = pos + 9 + length
        if end > n:
            break
        if op == Opcode.MESSAGE and length >= 22:
            last = _MSG.unpack_from(raw, pos + 9)[2]
        pos = end
    return pos, last


def _decompress(data: bytes | memoryview, compression: str, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return bytes(zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size))
    if compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(bytes(data)))
    raise RecordingFormatError(f"chunk compression {compression!r} is not supported")


# ============================================================================ writer


class McapFileWriter:
    """Write an MCAP file record by record (not thread-safe: use from one thread).

    Parameters
    ----------
    stream : binary file
        Opened for writing (``tell`` must work); a raw (unbuffered) file is fine: a write
        the OS takes only in part is continued.
    compression : {"zstd", "lz4", ""}
        Chunk compression.
    level : int
        zstd level (1 fast .. 19 small).
    chunk_size : int
        A chunk is closed once its uncompressed records exceed this size [bytes].
    profile, library : str
        Header fields.
    """

    def __init__(
        self,
        stream: IO[bytes],
        *,
        compression: str = "zstd",
        level: int = 3,
        chunk_size: int = 4 << 20,
        profile: str = "",
        library: str = "hisrig",
    ) -> None:
        if compression not in ("zstd", "lz4", ""):
            raise ValueError(f"compression={compression!r}: expected 'zstd', 'lz4' or ''")
        self._s = stream
        self._compression = compression
        self._level = level
        self._chunk_size = chunk_size
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._t_start = 0
        self._t_end = 0
        # the open chunk's records: a buffer allocated once and reused (no growth by realloc,
        # whose multi-MiB copies would hold the GIL), filled up to self._pos
        self._chunk = bytearray(chunk_size + _CHUNK_SLACK)
        self._pos = 0
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._chunk_t0 = 0
        self._chunk_t1 = 0
        self._finished = False
        self._put(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    # -- helpers ------------------------------------------------------------------------
    def _put(self, data: bytes | bytearray | memoryview) -> None:
        """Write all of ``data`` (an unbuffered stream may take part of it per call)."""
        n = self._s.write(data)
        if n is None or n >= len(data):
            return
        view = memoryview(data)
        while n < len(view):  # a raw file: the rest, or the error (ENOSPC) that stopped it
            k = self._s.write(view[n:])
            if not k:
                raise OSError(f"short write: {n} of {len(view)} bytes")
            n += k

    def _write_record(self, rec: Any) -> tuple[int, int]:
        b = RecordBuilder()
        rec.write(b)
        data = b.end()
        offset = self._s.tell()
        self._put(data)
        return offset, len(data)

    def tell(self) -> int:
        """Bytes written so far, including the open chunk's uncompressed size."""
        return self._s.tell() + self._pos

    @property
    def message_count(self) -> int:
        """Messages added so far."""
        return self._n_messages

    # -- records ------------------------------------------------------------------------
    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a schema record now (outside chunks); returns its id (1, 2, ...)."""
        sid = len(self._schemas) + 1
        rec = Schema(id=sid, name=name, encoding=encoding, data=data)
        self._schemas[sid] = rec
        self.close_chunk()
        self._write_record(rec)
        return sid

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Write a channel record now (outside chunks); returns its id (1, 2, ...)."""
        if schema_id and schema_id not in self._schemas:
            raise ValueError(f"{schema_id=}: no such schema")
        cid = len(self._channels) + 1
        rec = Channel(
            id=cid,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels[cid] = rec
        self.close_chunk()
        self._write_record(rec)
        return cid

    def add_message(
        self,
        channel_id: int,
        log_time: int,
        data: bytes,
        publish_time: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message to the open chunk (closed when it exceeds ``chunk_size``)."""
        if channel_id not in self._channels:
            raise ValueError(f"{channel_id=}: no such channel")
        if log_time < 0:
            raise ValueError(f"{log_time=}: MCAP times are unsigned ns")
        pt = log_time if publish_time is None else publish_time
        if not self._chunk_index:
            self._chunk_t0 = self._chunk_t1 = log_time
        else:
            self._chunk_t0 = min(self._chunk_t0, log_time)
            self._chunk_t1 = max(self._chunk_t1, log_time)
        pos = self._pos
        n = len(data)
        end = pos + _MSG_HEAD.size + n
        if end > len(self._chunk):
            self._grow(end)
        self._chunk_index.setdefault(channel_id, []).append((log_time, pos))
        buf = self._chunk
        _MSG_HEAD.pack_into(buf, pos, Opcode.MESSAGE, 22 + n, channel_id, sequence & 0xFFFFFFFF, log_time, pt)
        buf[pos + _MSG_HEAD.size : end] = data
        self._pos = end
        if self._n_messages == 0:
            self._t_start = self._t_end = log_time
        else:
            self._t_start = min(self._t_start, log_time)
            self._t_end = max(self._t_end, log_time)
        self._n_messages += 1
        self._counts[channel_id] = self._counts.get(channel_id, 0) + 1
        if end > self._chunk_size:
            self.close_chunk()

    def add_messages(self, channel_id: int, log_times: list[int], datas: list[bytes]) -> None:
        """Append many messages of one channel (as :meth:`add_message` each, one call).

        ``log_times`` [ns] must be >= 0; ``publish_time`` is the log time and ``sequence`` 0.
        """
        if channel_id not in self._channels:
            raise ValueError(f"{channel_id=}: no such channel")
        if not log_times:
            return
        if len(log_times) != len(datas):
            raise ValueError(f"{len(log_times)=} != {len(datas)=}")
        lo, hi = min(log_times), max(log_times)
        if lo < 0:
            raise ValueError(f"log_time={lo}: MCAP times are unsigned ns")
        if not self._chunk_index:
            self._chunk_t0, self._chunk_t1 = lo, hi
        else:
            self._chunk_t0 = min(self._chunk_t0, lo)
            self._chunk_t1 = max(self._chunk_t1, hi)
        if self._n_messages == 0:
            self._t_start, self._t_end = lo, hi
        else:
            self._t_start = min(self._t_start, lo)
            self._t_end = max(self._t_end, hi)
        index = self._chunk_index.setdefault(channel_id, [])
        head = _MSG_HEAD.size
        total = sum(map(len, datas)) + head * len(datas)
        pos = self._pos
        if pos + total > len(self._chunk):
            self._grow(pos + total)
        buf, pack, opcode = self._chunk, _MSG_HEAD.pack_into, Opcode.MESSAGE
        for t, data in zip(log_times, datas, strict=True):
            index.append((t, pos))
            n = len(data)
            pack(buf, pos, opcode, 22 + n, channel_id, 0, t, t)
            pos += head
            buf[pos : pos + n] = data
            pos += n
        self._pos = pos
        self._n_messages += len(datas)
        self._counts[channel_id] = self._counts.get(channel_id, 0) + len(datas)
        if pos > self._chunk_size:
            self.close_chunk()

    def _grow(self, size: int) -> None:
        """Room for ``size`` bytes of chunk records (a message larger than the slack)."""
        self._chunk.extend(bytes(size + _CHUNK_SLACK - len(self._chunk)))

    def close_chunk(self) -> None:
        """Compress and write the open chunk and its message indexes (no-op when empty)."""
        if not self._chunk_index:
            return
        # a view, no copy: a multi-MiB memcpy would hold the GIL (crc32, zstd and lz4 release it)
        raw = memoryview(self._chunk)[: self._pos]
        try:
            comp = _compress(raw, self._compression, self._level)
            cbytes = self._compression.encode()
            body = (
                _CHUNK_HEAD.pack(self._chunk_t0, self._chunk_t1, len(raw), zlib.crc32(raw))
                + struct.pack("<I", len(cbytes))
                + cbytes
                + _U64.pack(len(comp))
            )
            start = self._s.tell()
            self._put(_REC.pack(Opcode.CHUNK, len(body) + len(comp)))
            self._put(body)
            self._put(comp)
            chunk_len = self._s.tell() - start
            mi_start = self._s.tell()
            offsets: dict[int, int] = {}
            b = RecordBuilder()
            for cid, recs in self._chunk_index.items():
                offsets[cid] = mi_start + b.count
                MessageIndex(channel_id=cid, records=recs).write(b)
            mi = b.end()
            self._put(mi)
            self._chunk_indexes.append(
                ChunkIndex(
                    message_start_time=self._chunk_t0,
                    message_end_time=self._chunk_t1,
                    chunk_start_offset=start,
                    chunk_length=chunk_len,
                    message_index_offsets=offsets,
                    message_index_length=len(mi),
                    compression=self._compression,
                    compressed_size=len(comp),
                    uncompressed_size=len(raw),
                )
            )
        finally:
            raw.release()  # the buffer is reused for the next chunk
        self._pos = 0
        self._chunk_index = {}

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record now (closes the open chunk first)."""
        self.close_chunk()
        rec = Metadata(name=name, metadata={str(k): str(v) for k, v in data.items()})
        off, length = self._write_record(rec)
        self._metadata_indexes.append(MetadataIndex(offset=off, length=length, name=name))

    def add_attachment(self, name: str, data: bytes, media_type: str, log_time: int = 0, create_time: int = 0) -> None:
        """Write an attachment record now (closes the open chunk first)."""
        self.close_chunk()
        rec = Attachment(
            create_time=create_time,
            log_time=log_time,
            name=name,
            media_type=media_type,
            data=bytes(data),
        )
        off, length = self._write_record(rec)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=off,
                length=length,
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    def flush(self, *, fsync: bool = False) -> None:
        """Close the open chunk and flush the stream (and ``os.fsync`` it when asked)."""
        self.close_chunk()
        self._s.flush()
        if fsync:
            try:
                os.fsync(self._s.fileno())
            except (AttributeError, OSError, io.UnsupportedOperation):
                pass

    def finish(self) -> None:
        """Close the chunk, write DataEnd, the summary section, the footer and the closing magic."""
        if self._finished:
            return
        self._finished = True
        self.close_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._s.tell()
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, recs: list[Any]) -> None:
            if not recs:
                return
            g0 = b.count
            for r in recs:
                r.write(b)
            offsets.append(
                SummaryOffset(group_opcode=opcode, group_start=summary_start + g0, group_length=b.count - g0)
            )

        group(Opcode.SCHEMA, list(self._schemas.values()))
        group(Opcode.CHANNEL, list(self._channels.values()))
        group(
            Opcode.STATISTICS,
            [
                Statistics(
                    message_count=self._n_messages,
                    schema_count=len(self._schemas),
                    channel_count=len(self._channels),
                    attachment_count=len(self._attachment_indexes),
                    metadata_count=len(self._metadata_indexes),
                    chunk_count=len(self._chunk_indexes),
                    message_start_time=self._t_start,
                    message_end_time=self._t_end,
                    channel_message_counts=dict(self._counts),
                )
            ],
        )
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._put(summary)
        self._write_record(
            Footer(
                summary_start=summary_start,
                summary_offset_start=summary_offset_start,
                summary_crc=crc,
            )
        )
        self._put(MAGIC)
        self._s.flush()


# ============================================================================ reader


@dataclass(frozen=True, slots=True)
class SchemaInfo:
    """A schema record."""

    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True, slots=True)
class ChannelInfo:
    """A channel record."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict[str, str]


@dataclass(frozen=True, slots=True)
class AttachmentInfo:
    """An attachment record (its CRC checked)."""

    name: str
    media_type: str
    log_time: int
    create_time: int
    data: bytes


@dataclass(frozen=True, slots=True)
class ChunkInfo:
    """Where a chunk lies in the file and what its header says."""

    offset: int
    length: int
    start_ns: int
    end_ns: int
    compression: str
    uncompressed_size: int
    uncompressed_crc: int
    data_offset: int
    data_length: int
    salvage: int = 0
    """An incomplete chunk (the file ends inside it): the length of the leading complete
    records its cut-off data decompresses to [bytes]; 0 for a complete chunk."""


@dataclass(frozen=True, slots=True)
class RawMessage:
    """One message as stored (``data`` is a memoryview into the decompressed chunk)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: memoryview


@dataclass
class McapScan:
    """Index of an MCAP file built by one damage-tolerant pass over its top-level records.

    Reading stops at the first truncated record; an undecodable record or chunk is skipped
    (re-synchronising on the next valid chunk header).  Every problem is described in
    :attr:`problems`; :attr:`lost_bytes` counts the bytes that could not be used.
    """

    path: Path
    size: int = 0
    profile: str = ""
    library: str = ""
    schemas: dict[int, SchemaInfo] = field(default_factory=dict)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    attachments: list[AttachmentInfo] = field(default_factory=list)
    blocks: list[ChunkInfo | tuple[int, int]] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    lost_bytes: int = 0
    lost_chunks: int = 0
    lost_spans: list[tuple[int, int]] = field(default_factory=list)
    """Log-time ranges [ns] of messages known to be lost (lost chunks, the cut-off part of an
    incomplete one): ``(start, end)``, from the chunk headers."""
    salvaged_bytes: int = 0
    """Uncompressed record bytes read from incomplete chunks."""
    lost_record_bytes: int = 0
    """Uncompressed record bytes of an incomplete chunk that could not be read (its header's
    size less what was salvaged)."""
    truncated: bool = False
    complete: bool = False
    _buf: Any = None

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> McapScan:
        """Scan ``path``; raises :class:`RecordingFormatError` if it is not an MCAP file at all."""
        p = Path(path)
        scan = cls(path=p)
        with open(p, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size == 0:
                raise RecordingFormatError(f"{str(p)!r}: empty file (0 bytes), nothing to recover")
            buf: Any = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        scan._buf = buf
        scan.size = size
        if bytes(buf[:8]) != MAGIC[: min(8, size)] or size < 8:
            if size < 8 and bytes(buf[:size]) == MAGIC[:size]:
                scan.truncated = True
                scan.problems.append(f"file truncated inside the magic ({size} bytes)")
                return scan
            raise RecordingFormatError(f"{str(p)!r}: not an MCAP file (bad magic {bytes(buf[:8])!r})")
        scan._walk()
        return scan

    def close(self) -> None:
        """Release the memory map."""
        if self._buf is not None:
            self._buf.close()
            self._buf = None

    # -- the pass -------------------------------------------------------------------
    def _walk(self) -> None:
        buf, size = self._buf, self.size
        pos = 8
        while pos < size:
            if pos + 9 > size:
                self._truncate(pos, "a record header")
                return
            op, length = _REC.unpack_from(buf, pos)
            end = pos + 9 + length
            if op not in _KNOWN_OPCODES and op < 0x80:
                nxt = self._resync(pos + 1)
                self._damage(pos, nxt, f"invalid opcode 0x{op:02x}")
                if nxt is None:
                    return
                pos = nxt
                continue
            if end > size:
                if op == Opcode.CHUNK or length > size:
                    nxt = self._resync(pos + 1) if length > size else None
                    if nxt is not None:
                        self._damage(pos, nxt, f"record opcode 0x{op:02x} with impossible length {length}")
                        pos = nxt
                        continue
                if op == Opcode.CHUNK and self._salvage_chunk(pos, length):
                    return
                self._truncate(pos, f"record opcode 0x{op:02x} ({length} bytes)")
                return
            body = memoryview(buf)[pos + 9 : end]
            try:
                done = self._record(op, body, pos, end)
            except (EOFError, McapError, struct.error, UnicodeDecodeError, ValueError, IndexError) as err:
                nxt = self._resync(pos + 1)
                self._damage(pos, nxt, f"undecodable record opcode 0x{op:02x}: {type(err).__name__} {err}")
                if nxt is None:
                    return
                pos = nxt
                continue
            if done:
                return
            pos = end
        self.truncated = True
        self.problems.append(
            f"file ends at byte {size} on a record boundary without a footer: the recording "
            "was not closed (writer killed or file cut)"
        )

    def _salvage_chunk(self, pos: int, length: int) -> bool:
        """The file ends inside the chunk at ``pos``: keep the complete records its data
        decompresses to (a stream decoder reads a cut-off zstd/lz4 frame up to the cut).  The
        records cannot be CRC-checked (the CRC covers the whole chunk); a torn write shows as
        a record that does not parse and ends the prefix."""
        body = memoryview(self._buf)[pos + 9 : self.size]
        try:
            t0, t1, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
            (clen,) = struct.unpack_from("<I", body, 28)
            if clen > 16:
                return False
            comp = bytes(body[32 : 32 + clen]).decode()
            (dlen,) = _U64.unpack_from(body, 32 + clen)
            doff = 40 + clen
            if comp not in ("", "zstd", "lz4") or usize > MAX_UNCOMPRESSED_CHUNK or t1 < t0 or doff + dlen != length:
                return False
            raw = _decompress_prefix(body[doff:], comp)
        except (struct.error, UnicodeDecodeError):
            return False
        except Exception:  # noqa: BLE001 - zstd/lz4 raise their own error types
            return False
        usable, t_last = _complete_records(raw[:usize])
        self.lost_record_bytes += usize - usable
        if usable == 0:
            self.lost_spans.append((t0, t1))
            self._truncate(pos, f"a chunk (log time {t0}..{t1} ns) of which nothing decompresses")
            return True
        avail = self.size - pos - 9 - doff
        chunk = ChunkInfo(pos, self.size - pos, t0, t1, comp, usize, crc, pos + 9 + doff, avail, usable)
        self.blocks.append(chunk)
        self.truncated = True
        self.salvaged_bytes += usable
        lost_from = t0 if t_last is None else t_last
        if t1 > lost_from or usable < usize:
            self.lost_spans.append((lost_from, t1))
        self.problems.append(
            f"file truncated at byte {self.size} inside the chunk at byte {pos} (log time {t0}..{t1} ns): "
            f"{usable} of its {usize} record bytes read, "
            f"{(t1 - lost_from) / 1e9:.3f} s of log time after {lost_from} ns lost"
        )
        return True

    def _truncate(self, pos: int, what: str) -> None:
        self.truncated = True
        self.lost_bytes += self.size - pos
        self.problems.append(
            f"file truncated at byte {pos} of {self.size}: {what} is incomplete; {self.size - pos} trailing bytes lost"
        )

    def _damage(self, pos: int, nxt: int | None, why: str) -> None:
        end = self.size if nxt is None else nxt
        self.lost_bytes += end - pos
        tail = "no valid record follows" if nxt is None else f"resumed at byte {nxt}"
        self.problems.append(f"damaged bytes {pos}..{end}: {why}; {tail}")

    def _parse_chunk_header(self, body: memoryview, pos: int) -> ChunkInfo:
        t0, t1, usize, crc = _CHUNK_HEAD.unpack_from(body, 0)
        (clen,) = struct.unpack_from("<I", body, 28)
        if clen > 16:
            raise ValueError(f"compression name of {clen} bytes")
        comp = bytes(body[32 : 32 + clen]).decode()
        if comp not in ("", "zstd", "lz4"):
            raise ValueError(f"unknown chunk compression {comp!r}")
        (dlen,) = _U64.unpack_from(body, 32 + clen)
        doff = 40 + clen
        if doff + dlen != len(body):
            raise ValueError(f"chunk data length {dlen} does not match the record length {len(body)}")
        if usize > MAX_UNCOMPRESSED_CHUNK or t1 < t0:
            raise ValueError(f"implausible chunk header (uncompressed {usize} B, times {t0}..{t1})")
        return ChunkInfo(
            offset=pos,
            length=len(body) + 9,
            start_ns=t0,
            end_ns=t1,
            compression=comp,
            uncompressed_size=usize,
            uncompressed_crc=crc,
            data_offset=pos + 9 + doff,
            data_length=dlen,
        )

    def _resync(self, start: int) -> int | None:
        """Offset of the next plausible chunk record at or after ``start`` (None if none)."""
        buf, size = self._buf, self.size
        pos = start
        while True:
            pos = buf.find(b"\x06", pos, size)
            if pos < 0 or pos + 9 > size:
                return None
            (length,) = _U64.unpack_from(buf, pos + 1)
            if pos + 9 + length <= size and length >= 40:
                try:
                    self._parse_chunk_header(memoryview(buf)[pos + 9 : pos + 9 + length], pos)
                    return int(pos)
                except (ValueError, struct.error, UnicodeDecodeError):
                    pass
            pos += 1

    def _record(self, op: int, body: memoryview, pos: int, end: int) -> bool:
        if op == Opcode.CHUNK:
            self.blocks.append(self._parse_chunk_header(body, pos))
        elif op == Opcode.MESSAGE:
            if len(body) < 22:
                raise ValueError("message record shorter than its header")
            self.blocks.append((pos, end))
        elif op == Opcode.HEADER:
            h = Header.read(_stream(body))
            self.profile, self.library = h.profile, h.library
        elif op == Opcode.SCHEMA:
            # the first copy wins: the data section's records come before the summary's copies,
            # which an unverified summary (no summary CRC check here) must not overwrite
            s = Schema.read(_stream(body))
            self.schemas.setdefault(s.id, SchemaInfo(s.id, s.name, s.encoding, bytes(s.data)))
        elif op == Opcode.CHANNEL:
            c = Channel.read(_stream(body))
            self.channels.setdefault(c.id, ChannelInfo(c.id, c.topic, c.message_encoding, c.schema_id, c.metadata))
        elif op == Opcode.METADATA:
            m = Metadata.read(_stream(body))
            self.metadata.append((m.name, dict(m.metadata)))
        elif op == Opcode.ATTACHMENT:
            a = Attachment.read(_stream(body))
            (crc,) = struct.unpack_from("<I", body, len(body) - 4)
            if crc and zlib.crc32(body[:-4]) != crc:
                raise ValueError(f"attachment {a.name!r}: CRC mismatch")
            self.attachments.append(AttachmentInfo(a.name, a.media_type, a.log_time, a.create_time, bytes(a.data)))
        elif op == Opcode.FOOTER:
            self.complete = bytes(self._buf[end : end + 8]) == MAGIC
            if not self.complete:
                self.problems.append("footer found but the closing magic is missing or damaged")
            return True
        # DataEnd, indexes, statistics, summary offsets: nothing to keep (rebuilt on recovery)
        return False

    # -- messages -------------------------------------------------------------------
    def chunk_records(self, chunk: ChunkInfo) -> bytes | None:
        """The decompressed, CRC-checked records of ``chunk`` (None and a problem noted if bad)."""
        data = memoryview(self._buf)[chunk.data_offset : chunk.data_offset + chunk.data_length]
        if chunk.salvage:
            return _decompress_prefix(data, chunk.compression)[: chunk.salvage]
        try:
            raw = _decompress(data, chunk.compression, chunk.uncompressed_size)
        except Exception as err:  # noqa: BLE001 - zstd/lz4 raise their own error types
            self._lost_chunk(chunk, f"cannot decompress ({type(err).__name__}: {err})")
            return None
        if len(raw) != chunk.uncompressed_size:
            self._lost_chunk(chunk, f"decompressed to {len(raw)} bytes, header says {chunk.uncompressed_size}")
            return None
        if chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
            self._lost_chunk(chunk, "CRC mismatch of the decompressed records")
            return None
        return raw

    def _lost_chunk(self, chunk: ChunkInfo, why: str) -> None:
        key = f"chunk at byte {chunk.offset}"
        if any(p.startswith(key) for p in self.problems):
            return
        self.lost_chunks += 1
        self.lost_bytes += chunk.length
        self.lost_spans.append((chunk.start_ns, chunk.end_ns))
        self.problems.append(
            f"{key} ({chunk.length} bytes, log time {chunk.start_ns}..{chunk.end_ns} ns) skipped: {why}"
        )

    def iter_messages(
        self,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        channel_ids: set[int] | None = None,
    ) -> Iterator[RawMessage]:
        """Messages in file order, optionally only those with ``start_ns <= log_time < end_ns``.

        Chunks whose header time range lies outside the window are not decompressed.
        Schemas and channels found inside chunks (other writers) are added as they appear.
        """
        for _block, msg in self.iter_block_messages(start_ns=start_ns, end_ns=end_ns, channel_ids=channel_ids):
            yield msg

    def iter_block_messages(
        self,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        channel_ids: set[int] | None = None,
    ) -> Iterator[tuple[ChunkInfo | None, RawMessage]]:
        """:meth:`iter_messages`, each message with the chunk it came from (None outside chunks)."""
        lo = -1 if start_ns is None else start_ns
        hi = 1 << 64 if end_ns is None else end_ns
        for block in self.blocks:
            if isinstance(block, tuple):
                body = memoryview(self._buf)[block[0] + 9 : block[1]]
                msg = _message(body)
                if lo <= msg.log_time < hi and (channel_ids is None or msg.channel_id in channel_ids):
                    yield None, msg
                continue
            if block.end_ns < lo or block.start_ns >= hi:
                continue
            raw = self.chunk_records(block)
            if raw is None:
                continue
            for msg in self._chunk_messages(block, raw, lo, hi, channel_ids):
                yield block, msg

    def _chunk_messages(
        self, chunk: ChunkInfo, raw: bytes, lo: int, hi: int, channel_ids: set[int] | None
    ) -> Iterator[RawMessage]:
        view = memoryview(raw)
        pos, n = 0, len(raw)
        while pos < n:
            if pos + 9 > n:
                self.problems.append(f"chunk at byte {chunk.offset}: trailing {n - pos} bytes ignored")
                return
            op, length = _REC.unpack_from(raw, pos)
            end = pos + 9 + length
            if end > n:
                self.problems.append(f"chunk at byte {chunk.offset}: record at {pos} overruns the chunk")
                return
            body = view[pos + 9 : end]
            try:
                if op == Opcode.MESSAGE:
                    if channel_ids is not None and length >= 2:
                        (cid,) = _U16.unpack_from(raw, pos + 9)
                        if cid not in channel_ids:
                            pos = end
                            continue
                    msg = _message(body)
                    if lo <= msg.log_time < hi and (channel_ids is None or msg.channel_id in channel_ids):
                        yield msg
                elif op == Opcode.SCHEMA:
                    s = Schema.read(_stream(body))
                    self.schemas.setdefault(s.id, SchemaInfo(s.id, s.name, s.encoding, bytes(s.data)))
                elif op == Opcode.CHANNEL:
                    c = Channel.read(_stream(body))
                    self.channels.setdefault(
                        c.id,
                        ChannelInfo(c.id, c.topic, c.message_encoding, c.schema_id, c.metadata),
                    )
            except (EOFError, McapError, struct.error, UnicodeDecodeError, ValueError) as err:
                self.problems.append(f"chunk at byte {chunk.offset}: bad record at {pos}: {err}")
                return
            pos = end

    def all_channels(self) -> dict[int, ChannelInfo]:
        """Channels including those defined inside chunks (decompresses chunks if needed)."""
        if any(isinstance(b, ChunkInfo) for b in self.blocks) and not self.channels:
            for _ in self.iter_messages():
                pass
        return self.channels


def _stream(body: memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(body)))


def _message(body: memoryview) -> RawMessage:
    if len(body) < 22:
        raise ValueError("message record shorter than its header")
    cid, seq, lt, pt = _MSG.unpack_from(body, 0)
    return RawMessage(cid, seq, lt, pt, body[22:])


# ============================================================================ recovery


@dataclass(frozen=True, slots=True)
class RecoverReport:
    """What :func:`recover_mcap` salvaged.

    Attributes
    ----------
    messages : int
        Messages copied to the new file.
    chunks_lost : int
        Damaged chunks skipped.
    lost_bytes : int
        Bytes of the input that could not be used.
    problems : tuple of str
        What was wrong, in file order.
    was_complete : bool
        Whether the input ended with its footer and closing magic (it was finished normally).
    """

    messages: int
    chunks_lost: int
    lost_bytes: int
    problems: tuple[str, ...]
    was_complete: bool
    frames: int = 0
    """CAN frames recovered (records on ``/can/frames``)."""
    lost_spans: tuple[tuple[int, int], ...] = ()
    """Log-time ranges [ns] known to be lost (lost chunks, the cut-off part of the last one)."""
    salvaged_bytes: int = 0
    """Record bytes read from an incomplete chunk (the file ended inside it)."""
    salvaged_frames: int = 0
    """CAN frames among :attr:`frames` that came from that incomplete chunk."""
    lost_record_bytes: int = 0
    """Record bytes of that chunk that could not be read (its header's size less the salvaged)."""

    @property
    def lost_time_s(self) -> float:
        """Log time covered by :attr:`lost_spans` [s]."""
        return sum(b - a for a, b in self.lost_spans) / 1e9


def recover_mcap(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> RecoverReport:
    """Copy every intact record of ``src`` into a new valid, indexed MCAP file ``dst``.

    Streams chunk by chunk (memory: one chunk); schemas and channels first seen inside a chunk
    (other writers) are registered when they appear.  The complete records at the start of an
    incomplete chunk (the file ends inside it) are kept.  What was lost (bytes, chunks, log-time
    spans, problems) is written into ``dst`` as the ``hisrig.recovered`` metadata record, which
    readers report as damage of the recovered file.

    Parameters
    ----------
    src : path
        The damaged or truncated MCAP file (read only).
    dst : path
        The new file; must differ from ``src``.

    Returns
    -------
    RecoverReport

    Raises
    ------
    RecordingFormatError
        Not an MCAP file, or nothing to recover (no message; no CAN frame in a file with a
        ``/can/frames`` topic): ``dst`` is not left behind.
    """
    from hisrig.atomic import same_file

    if Path(src).resolve() == Path(dst).resolve() or same_file(src, dst):
        raise ValueError(f"{dst=}: must differ from the damaged input")
    scan = McapScan.open(src)
    try:
        with open(dst, "wb") as f:
            w = McapFileWriter(f, profile=scan.profile, library=scan.library or "hisrig recover")
            sid_map: dict[int, int] = {}
            cid_map: dict[int, int] = {}

            def register(cid: int) -> int | None:
                c = scan.channels.get(cid)
                if c is None:
                    return None
                if c.schema_id and c.schema_id not in sid_map:
                    sch = scan.schemas.get(c.schema_id)
                    if sch is None:
                        return None
                    sid_map[c.schema_id] = w.add_schema(sch.name, sch.encoding, sch.data)
                cid_map[cid] = w.add_channel(c.topic, c.message_encoding, sid_map.get(c.schema_id, 0), c.metadata)
                return cid_map[cid]

            for cid in sorted(scan.channels):
                register(cid)
            for name, meta in scan.metadata:
                w.add_metadata(name, meta)
            for a in scan.attachments:
                w.add_attachment(a.name, a.data, a.media_type, a.log_time, a.create_time)
            orphan = n = frames = salvaged_frames = 0
            has_frames = False
            for block, m in scan.iter_block_messages():
                out = cid_map.get(m.channel_id)
                if out is None:
                    out = register(m.channel_id)
                    if out is None:
                        orphan += 1
                        continue
                w.add_message(out, m.log_time, bytes(m.data), m.publish_time, m.sequence)
                n += 1
                ch = scan.channels.get(m.channel_id)
                if ch is not None and ch.topic == FRAMES_TOPIC:
                    has_frames = True
                    k = len(m.data) // _frame_size(ch)
                    frames += k
                    if block is not None and block.salvage:
                        salvaged_frames += k
            has_frames = has_frames or any(c.topic == FRAMES_TOPIC for c in scan.channels.values())
            problems = list(scan.problems)
            if orphan:
                problems.append(f"{orphan} messages dropped: their channel or schema record was lost")
            if n == 0 or (has_frames and frames == 0):
                what = "no message" if n == 0 else f"{n} messages but no CAN frame"
                raise RecordingFormatError(
                    f"{str(src)!r}: nothing to recover ({what}); {scan.lost_bytes} bytes lost"
                    + (f"; first problem: {problems[0]}" if problems else "")
                )
            spans = tuple(scan.lost_spans)
            w.add_metadata(
                "hisrig.recovered",
                {
                    "source": str(src),
                    "messages": str(n),
                    "frames": str(frames),
                    "lost_chunks": str(scan.lost_chunks),
                    "lost_bytes": str(scan.lost_bytes),
                    "lost_spans_ns": json.dumps([list(x) for x in spans]),
                    "lost_time_s": repr(sum(b - a for a, b in spans) / 1e9),
                    "salvaged_bytes": str(scan.salvaged_bytes),
                    "salvaged_frames": str(salvaged_frames),
                    "lost_record_bytes": str(scan.lost_record_bytes),
                    "was_complete": str(scan.complete).lower(),
                    "problems": "\n".join(problems),
                },
            )
            w.finish()
    except BaseException:
        scan.close()
        Path(dst).unlink(missing_ok=True)
        raise
    scan.close()
    return RecoverReport(
        messages=n,
        chunks_lost=scan.lost_chunks,
        lost_bytes=scan.lost_bytes,
        problems=tuple(problems),
        was_complete=scan.complete,
        frames=frames,
        lost_spans=spans,
        salvaged_bytes=scan.salvaged_bytes,
        salvaged_frames=salvaged_frames,
        lost_record_bytes=scan.lost_record_bytes,
    )


def _frame_size(ch: ChannelInfo) -> int:
    try:
        return max(1, int(ch.metadata.get("record_size", "88")))
    except ValueError:
        return 88
