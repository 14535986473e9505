"""The one reader of session files (MCAP): every intact record, and one policy for damage.

``inspect``, ``inspect --repair``, ``dataset build`` and the calibration all read through
:func:`read_mcap` (a path) or :func:`scan_mcap` (the file's bytes). The file is walked record
by record in file order; chunks are decompressed (zstd, lz4 or none) and checked against their
CRC and size, and inside them message records are kept by channel id without being decoded
(only the channels of ``topics``, or all of them).

**Damage.** Where a record does not parse — a wrong opcode, a length that runs past the data,
a string or map that overruns its record, a chunk whose CRC, size or decompression fails — it
is skipped and reading resumes at the next valid record: the next offset the file's chunk /
metadata / attachment indexes name, or, scanning forward, the next position holding a record
that parses completely (a chunk: decompressed and CRC-checked; any other record: parsed and
followed by a plausible record header). A damaged chunk therefore costs that chunk, not the
rest of the file. The message-index records that follow a lost chunk say how many messages it
held, on which channels and over which log times; each :class:`Damage` reports that.

**The summary.** A finished file ends with a footer that points at its summary section; when
the summary's CRC matches, its schemas and channels are known before the walk (so messages
after a lost channel record are still attributed) and every indexed record's offset and
length is trusted: a chunk whose length field disagrees with the chunk index is read by the
index (its content is still CRC-checked). The summary's statistics say how many messages the
writer wrote (:attr:`McapRead.expected_messages`).

**Truncation.** A file whose recorder was killed has no footer and its last record is cut
short; every complete record before it is kept and :attr:`McapRead.ending` says where the
file stopped.
"""

from __future__ import annotations

import bisect
import dataclasses
import json
import re
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import lz4.frame  # mcap's own dependencies for chunk compression
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode as Op
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

MAGIC = b"\x89MCAP0\r\n"


def record_name(op: int) -> str:
    """An opcode's record name ("chunk", "message index"; "bytes" for no record's)."""
    try:
        return Op(op).name.lower().replace("_", " ")
    except ValueError:
        return "bytes"


#: Records that may appear in the data section (between the magic and the data-end record).
DATA_RECORDS = frozenset({Op.HEADER, Op.SCHEMA, Op.CHANNEL, Op.MESSAGE, Op.CHUNK,
                          Op.MESSAGE_INDEX, Op.ATTACHMENT, Op.METADATA, Op.DATA_END})  # fmt: skip
_FOOTER_SIZE = 9 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
# a record header (opcode of the data section, u64 length < 4 GiB) anywhere: resync candidates
_CANDIDATE = re.compile(rb"(?=[\x01\x03-\x07\x09\x0c\x0f][\x00-\xff]{4}\x00\x00\x00\x00)", re.S)


_RECORD_CLASSES: dict[int, Any] = {
    Op.HEADER: Header, Op.SCHEMA: Schema, Op.CHANNEL: Channel, Op.MESSAGE_INDEX: MessageIndex,
    Op.ATTACHMENT: Attachment, Op.METADATA: Metadata,
}  # fmt: skip


class SessionFileError(ValueError):
    """A file is not a readable session (missing, empty, not MCAP, no channels)."""


#: A message record's fixed fields, as stored: channel id, sequence, log and publish time.
MESSAGE_HEADER = np.dtype(
    [("channel_id", "<u2"), ("sequence", "<u4"), ("log_time", "<u8"), ("publish_time", "<u8")]
)


@dataclass
class ChannelMessages:
    """The messages kept of one channel, in file order: each one's 22 header bytes (see
    :data:`MESSAGE_HEADER`) and its payload. The header fields are numpy columns
    (``log_ns``, ``publish_ns``, ``sequence``), decoded at once on first use."""

    channel: Channel
    heads: list[bytes] = field(default_factory=list)
    data: list[bytes] = field(default_factory=list)
    _table: np.ndarray | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.data)

    def table(self) -> np.ndarray:
        """The header fields of every message, a structured array of :data:`MESSAGE_HEADER`."""
        if self._table is None or len(self._table) != len(self.heads):
            self._table = np.frombuffer(b"".join(self.heads), dtype=MESSAGE_HEADER)
        return self._table

    @property
    def log_ns(self) -> np.ndarray:
        return self.table()["log_time"].astype(np.int64)

    @property
    def publish_ns(self) -> np.ndarray:
        return self.table()["publish_time"].astype(np.int64)

    @property
    def sequence(self) -> np.ndarray:
        return self.table()["sequence"].astype(np.int64)

    def _truncate(self, n: int) -> None:
        del self.heads[n:], self.data[n:]
        self._table = None


@dataclass
class Damage:
    """A byte range of the file that could not be read and was skipped.

    Attributes:
        start, end: the skipped bytes ``[start, end)``.
        record: what was there (``"chunk"``, ``"metadata"``, …; ``"bytes"`` when the first
            bytes are no record header at all).
        reason: why it was not read.
        messages: messages lost (None where unknowable: no message index followed it).
        topics: messages lost per topic, where known.
        log_start_ns, log_end_ns: the log times of the lost messages, where known.
        kept: the record was read all the same (a chunk by its index).
    """

    start: int
    end: int
    record: str
    reason: str
    messages: int | None = None
    topics: dict[str, int] = field(default_factory=dict)
    log_start_ns: int | None = None
    log_end_ns: int | None = None
    kept: bool = False

    def describe(self, t0_ns: int = 0) -> str:
        """One line: where, what, how many messages, over which log times (s after ``t0_ns``)."""
        done = "damaged" if self.kept else "skipped"
        text = f"{self.record} at bytes {self.start}–{self.end} {done} ({self.reason})"
        lost = (
            "messages lost: unknown" if self.messages is None else f"{self.messages} messages lost"
        )
        if self.topics:
            lost += " (" + ", ".join(f"{t} {n}" for t, n in sorted(self.topics.items())) + ")"
        if self.log_start_ns is not None and self.log_end_ns is not None:
            a, b = (self.log_start_ns - t0_ns) * 1e-9, (self.log_end_ns - t0_ns) * 1e-9
            lost += f", log time {a:.3f}–{b:.3f} s"
        return f"{text}; {lost}"

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class McapRead:
    """What was read from one MCAP file.

    Attributes:
        where: the file's name in messages.
        complete: the file was finished (a data-end record, or a valid footer, was reached).
        ending: where and why reading stopped early when it is not complete ("" if it is).
        damage: the byte ranges skipped inside the file, in file order.
        streams: the kept messages per channel id (``topics``' channels only, if given).
        messages: message records read, on every channel; ``chunks``: chunks read.
        expected_messages: the message count of the file's summary statistics (None without
            an intact summary).
        indexed: the summary's indexes were used.
    """

    where: str
    complete: bool = False
    ending: str = ""
    damage: list[Damage] = field(default_factory=list)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    streams: dict[int, ChannelMessages] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    messages: int = 0
    chunks: int = 0
    expected_messages: int | None = None
    indexed: bool = False

    def topic(self, name: str) -> ChannelMessages | None:
        """The kept messages on topic ``name`` (its channels joined in id order), or None."""
        parts = [s for s in self.streams.values() if s.channel.topic == name]
        if len(parts) <= 1:
            return parts[0] if parts else None
        out = ChannelMessages(parts[0].channel)
        for p in parts:
            out.heads += p.heads
            out.data += p.data
        return out

    def channel_metadata(self) -> dict[str, dict[str, str]]:
        """Each kept topic's channel metadata."""
        return {s.channel.topic: dict(s.channel.metadata) for s in self.streams.values()}

    @property
    def problems(self) -> list[str]:
        """What was not read, one line each: the damage, then where the file ended early."""
        t0 = min((int(s.log_ns.min()) for s in self.streams.values() if len(s)), default=0)
        return [d.describe(t0) for d in self.damage] + ([self.ending] if self.ending else [])

    @property
    def path(self) -> Path:
        return Path(self.where)

    @property
    def message_count(self) -> int:
        """Messages kept."""
        return sum(len(s) for s in self.streams.values())

    def decoded(self, topic: str) -> list[tuple[int, int, Any]]:
        """(log_time, publish_time, decoded JSON) of every kept message on ``topic``."""
        s = self.topic(topic)
        if s is None:
            return []
        return [
            (t, p, json.loads(d)) for t, p, d in zip(s.log_ns, s.publish_ns, s.data, strict=True)
        ]

    def channel_stats(self) -> dict[str, ChannelStats]:
        """Per topic: count, first and last log time, sequence gaps (of the kept messages)."""
        out: dict[str, ChannelStats] = {}
        for s in self.streams.values():
            if not len(s):
                continue
            schema = self.schemas.get(s.channel.schema_id)
            first, last = int(s.log_ns.min()), int(s.log_ns.max())
            name = schema.name if schema else ""
            st = out.setdefault(
                s.channel.topic, ChannelStats(s.channel.topic, name, 0, first, last)
            )
            st.count += len(s)
            st.first_ns, st.last_ns = min(st.first_ns, first), max(st.last_ns, last)
            st.sequence_gaps += int((np.diff(s.sequence) != 1).sum())
        return out

    def metadata_values(self, name: str) -> dict[str, Any]:
        """The metadata record ``name`` with its JSON values decoded ({} if absent)."""
        return {k: _maybe_json(v) for k, v in self.metadata.get(name, {}).items()}

    def session_metadata(self) -> dict[str, Any]:
        return self.metadata_values("session")

    def summary(self) -> dict[str, Any]:
        """The ``summary`` metadata record the recorder stores when it finishes."""
        return self.metadata_values("summary")


@dataclass
class ChannelStats:
    topic: str
    schema: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    sequence_gaps: int = 0

    @property
    def rate_hz(self) -> float:
        span = (self.last_ns - self.first_ns) * 1e-9
        return (self.count - 1) / span if span > 0 and self.count > 1 else 0.0


def _maybe_json(v: str) -> Any:
    try:
        return json.loads(v)
    except json.JSONDecodeError:
        return v


class _Bad(Exception):
    """The record at a position does not parse (internal to the walk)."""


class _Stream(ReadDataStream):
    """mcap's record parser input that refuses to read past the end of its record."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise _Bad("a field runs past the end of its record")
        return data


def _parse(cls: Any, body: memoryview | bytes) -> Any:
    """Parse one record body with mcap's record class, requiring that it uses every byte."""
    stream = _Stream(BytesIO(body))
    try:
        record = cls.read(stream)
    except _Bad:
        raise
    except Exception as e:  # struct, UTF-8 and EndOfFile errors of a damaged record
        raise _Bad(f"{type(e).__name__}: {e}" if str(e) else type(e).__name__) from e
    if stream.count != len(body):
        raise _Bad(f"{len(body) - stream.count} bytes left over after its fields")
    return record


def _decompress(compression: str, payload: memoryview, size: int) -> bytes:
    if compression == "zstd":
        return zstandard.decompress(payload, max_output_size=size)
    if compression == "lz4":
        return bytes(lz4.frame.decompress(payload))
    if compression == "":
        return bytes(payload)
    raise _Bad(f"unsupported chunk compression {compression!r}")


def read_bytes(path: Path) -> bytes:
    """The whole file ``path``; :class:`SessionFileError` naming it if it is not a file."""
    try:
        return path.read_bytes()
    except FileNotFoundError as e:
        raise SessionFileError(f"{path}: no such file") from e
    except IsADirectoryError as e:
        raise SessionFileError(f"{path}: is a directory, not a session file") from e


def read_mcap(path: str | Path, topics: Iterable[str] | None = None) -> McapRead:
    """Read the MCAP file ``path`` (see the module docstring); keep ``topics`` (None: all)."""
    path = Path(path)
    return scan_mcap(read_bytes(path), str(path), topics)


def scan_mcap(data: bytes, where: str, topics: Iterable[str] | None = None) -> McapRead:
    """Read an MCAP file held in ``data``; ``where`` names it in messages.

    Raises :class:`SessionFileError` for an empty file and one that is not MCAP; everything
    else that is wrong is reported in the result (``complete``, ``ending``, ``damage``)."""
    if len(data) == 0:
        raise SessionFileError(f"{where}: empty file (the recorder may have been killed at once)")
    if data[:8] != MAGIC:
        raise SessionFileError(f"{where}: not an MCAP file (it starts with {bytes(data[:8])!r})")
    return _Walk(data, where, None if topics is None else frozenset(topics)).run()


class _Walk:
    """One pass over a file's records; builds the :class:`McapRead`."""

    def __init__(self, data: bytes, where: str, topics: frozenset[str] | None) -> None:
        self.data, self.view, self.topics = data, memoryview(data), topics
        self.out = McapRead(where=where)
        self.known: dict[int, int] = {}  # offset -> length of an indexed record (with header)
        self.known_at: list[int] = []  # the same offsets, sorted
        self.chunk_index: dict[int, ChunkIndex] = {}
        self.lost: Damage | None = None  # the damaged chunk the next message indexes describe

    # -- the summary ---------------------------------------------------------------------

    def footer(self) -> int:
        """Where the data section ends: the summary (or footer) start of a finished file,
        else the end of the file. Loads an intact summary's channels and indexes."""
        data, n = self.data, len(self.data)
        fpos = n - 8 - _FOOTER_SIZE
        if fpos < 8 or data[n - 8 :] != MAGIC or data[fpos] != Op.FOOTER:
            return n
        if struct.unpack_from("<Q", data, fpos + 1)[0] != 20:
            return n
        summary_start, _, crc = struct.unpack_from("<QQI", data, fpos + 9)
        if summary_start == 0:
            return fpos
        if not 8 < summary_start <= fpos or (
            crc and zlib.crc32(self.view[summary_start : n - 12]) != crc
        ):
            why = "no intact summary"
        else:
            try:
                self.summary(summary_start, fpos)
                self.out.indexed = True
                return summary_start
            except _Bad as e:
                self.known.clear()
                self.chunk_index.clear()
                why = str(e)
        why += ": read without the index"
        self.out.damage.append(Damage(summary_start, fpos, "summary", why, messages=0))
        return fpos

    def summary(self, start: int, end: int) -> None:
        pos, view, out = start, self.view, self.out
        while pos < end:
            if pos + 9 > end:
                raise _Bad("the summary ends inside a record header")
            op, length = struct.unpack_from("<BQ", self.data, pos)
            body = view[pos + 9 : pos + 9 + length]
            if pos + 9 + length > end:
                raise _Bad("a summary record runs past the footer")
            if op == Op.SCHEMA:
                s = _parse(Schema, body)
                out.schemas[s.id] = s
            elif op == Op.CHANNEL:
                self.channel(_parse(Channel, body))
            elif op == Op.CHUNK_INDEX:
                ci = _parse(ChunkIndex, body)
                self.known[ci.chunk_start_offset] = ci.chunk_length
                self.chunk_index[ci.chunk_start_offset] = ci
            elif op in (Op.METADATA_INDEX, Op.ATTACHMENT_INDEX):
                idx = _parse(MetadataIndex if op == Op.METADATA_INDEX else AttachmentIndex, body)
                self.known[idx.offset] = idx.length
            elif op == Op.STATISTICS:
                out.expected_messages = _parse(Statistics, body).message_count
            pos += 9 + length
        self.known_at = sorted(self.known)

    # -- the data section ----------------------------------------------------------------

    def run(self) -> McapRead:
        limit = self.footer()
        finished = limit < len(self.data)  # a valid footer
        pos = 8
        while pos < limit:
            try:
                end, op = self.record(pos, limit)
            except _Bad as e:  # resume after it: where its index says it ends, else scan on
                nxt = self.resync(pos + self.known.get(pos, 1), limit)
                op = self.data[pos]
                what = record_name(op) if op in DATA_RECORDS else "bytes"
                if nxt is None and not finished:  # nothing readable after it: the file ends
                    self.out.ending = self.cut_short(pos, limit, what, e)
                    break
                self.lost = Damage(pos, nxt or limit, what, str(e))
                self.out.damage.append(self.lost)
                if what not in ("chunk", "message", "bytes"):
                    self.lost.messages = 0  # an index, schema, channel, metadata …
                if nxt is None:
                    break
                pos = nxt
                continue
            if op == Op.DATA_END:
                break
            pos = end
        else:
            if not finished and not self.out.ending:
                self.out.ending = "the file ends without a data-end record"
        self.out.complete = not self.out.ending
        self.out.damage.sort(key=lambda d: d.start)
        return self.out

    def cut_short(self, pos: int, limit: int, what: str, e: _Bad) -> str:
        if pos + 9 > limit:
            return "the file ends without a data-end record (inside a record header)"
        length = struct.unpack_from("<Q", self.data, pos + 1)[0]
        if pos + 9 + length > limit:
            return f"the last {what} record is cut short ({limit - pos - 9} of {length} bytes)"
        return f"the file ends after a damaged {what} record at byte {pos} ({e})"

    def record(self, pos: int, limit: int) -> tuple[int, int]:
        """Read the record at ``pos``; return its end and opcode. Raises :class:`_Bad`."""
        if pos + 9 > limit:
            raise _Bad("a record header is cut short")
        op, length = struct.unpack_from("<BQ", self.data, pos)
        if op not in DATA_RECORDS:
            raise _Bad(f"opcode 0x{op:02x} is no data-section record")
        indexed = self.known.get(pos)
        if indexed is not None and indexed != length + 9:
            self.chunk_by_index(pos, limit, op, length, indexed)
            return pos + indexed, op
        end = pos + 9 + length
        if end > limit:
            raise _Bad(f"its length ({length} bytes) runs past the end of the data")
        k = bisect.bisect_right(self.known_at, pos)
        if k < len(self.known_at) and self.known_at[k] < end:
            raise _Bad(f"its length ({length} bytes) runs over the record at {self.known_at[k]}")
        self.body(op, self.view[pos + 9 : end])
        return end, op

    def chunk_by_index(self, pos: int, limit: int, op: int, length: int, indexed: int) -> None:
        """A chunk whose length field disagrees with the chunk index: read it by the index
        if its header is the indexed chunk's (times and size)."""
        ci = self.chunk_index.get(pos)
        header = struct.unpack_from("<QQQ", self.data, pos + 9) if pos + 33 <= limit else None
        if (
            op != Op.CHUNK
            or ci is None
            or pos + indexed > limit
            or header != (ci.message_start_time, ci.message_end_time, ci.uncompressed_size)
        ):
            raise _Bad(f"its length field says {length} bytes, the index {indexed - 9}")
        self.body(op, self.view[pos + 9 : pos + indexed])
        why = f"its length field says {length} bytes, the chunk index {indexed - 9}"
        reason = f"{why}: read by the index, CRC-checked"
        self.out.damage.append(Damage(pos, pos + indexed, "chunk", reason, 0, kept=True))

    def parse(self, op: int, body: memoryview) -> Any:
        """Parse (and check) one record body: a chunk gives its decompressed records."""
        if op == Op.CHUNK:
            chunk = _parse(Chunk, body)
            try:
                buf = _decompress(chunk.compression, chunk.data, chunk.uncompressed_size)
            except _Bad:
                raise
            except Exception as e:  # zstd and lz4 errors
                raise _Bad(f"decompression failed ({type(e).__name__}: {e})") from e
            if len(buf) != chunk.uncompressed_size:
                raise _Bad(f"it decompresses to {len(buf)} bytes, not {chunk.uncompressed_size}")
            if chunk.uncompressed_crc and zlib.crc32(buf) != chunk.uncompressed_crc:
                raise _Bad("its CRC does not match")
            return buf
        if op == Op.MESSAGE:  # a file written without chunks
            if len(body) < 22:
                raise _Bad("a message record shorter than its fields")
            return bytes(body)
        crc = struct.unpack_from("<I", body, len(body) - 4)[0] if len(body) >= 4 else 0
        if op == Op.ATTACHMENT and crc and zlib.crc32(body[:-4]) != crc:
            raise _Bad("its CRC does not match")
        return _parse(_RECORD_CLASSES[op], body) if op in _RECORD_CLASSES else None

    def body(self, op: int, body: memoryview) -> None:
        """Parse one record and keep what it holds."""
        if op == Op.MESSAGE_INDEX:  # only read after a lost chunk, which it describes
            if self.lost is not None:
                self.describe_lost(self.parse(op, body))
            return  # and it keeps the lost chunk in view
        record, out = self.parse(op, body), self.out
        if op == Op.CHUNK:
            self.chunk(record)
            out.chunks += 1
        elif op == Op.MESSAGE:
            self.message(record)
        elif op == Op.CHANNEL:
            self.channel(record)
        elif op == Op.SCHEMA:
            out.schemas[record.id] = record
        elif op == Op.METADATA:
            out.metadata[record.name] = dict(record.metadata)
        elif op == Op.ATTACHMENT:
            out.attachments.append(record)
        self.lost = None

    def describe_lost(self, index: MessageIndex) -> None:
        """Count the messages of the lost chunk from a message index that follows it."""
        lost = self.lost
        assert lost is not None
        if not index.records:
            return
        ch = self.out.channels.get(index.channel_id)
        topic = ch.topic if ch is not None else f"channel {index.channel_id}"
        lost.topics[topic] = lost.topics.get(topic, 0) + len(index.records)
        lost.messages = (lost.messages or 0) + len(index.records)
        times = [t for t, _ in index.records]
        lo, hi = min(times), max(times)
        lost.log_start_ns = lo if lost.log_start_ns is None else min(lo, lost.log_start_ns)
        lost.log_end_ns = hi if lost.log_end_ns is None else max(hi, lost.log_end_ns)

    def channel(self, ch: Channel) -> None:
        if ch.id in self.out.channels:
            return
        self.out.channels[ch.id] = ch
        if self.topics is None or ch.topic in self.topics:
            self.out.streams[ch.id] = ChannelMessages(ch)

    def chunk(self, buf: bytes) -> None:
        """Keep the messages of a chunk's records; keep nothing of a chunk that does not parse."""
        streams = self.out.streams
        kept = {cid: len(s) for cid, s in streams.items()}
        sinks = {cid: (s.heads.append, s.data.append) for cid, s in streams.items()}
        stop = len(buf)
        buf += bytes(16)  # padding: the last record's header can be read as "<BQH"
        unpack, p, messages, get = struct.unpack_from, 0, 0, sinks.get
        message = int(Op.MESSAGE)  # a plain int: the loop runs once per message
        try:
            while p < stop:
                op, length, channel_id = unpack("<BQH", buf, p)
                body = p + 9
                p = body + length
                if op == message:
                    messages += 1
                    sink = get(channel_id)
                    if sink is not None:
                        sink[0](buf[body : body + 22])
                        sink[1](buf[body + 22 : p])
                elif op == Op.CHANNEL:
                    self.channel(_parse(Channel, memoryview(buf)[body:p]))
                    sinks.update((c, (s.heads.append, s.data.append)) for c, s in streams.items())
                elif op == Op.SCHEMA:
                    schema = _parse(Schema, memoryview(buf)[body:p])
                    self.out.schemas[schema.id] = schema
            if p != stop:
                raise _Bad("a record inside it runs past its end")
        except _Bad:
            for cid, s in streams.items():
                s._truncate(kept.get(cid, 0))
            raise
        self.out.messages += messages

    def message(self, body: bytes) -> None:
        self.out.messages += 1
        sink = self.out.streams.get(struct.unpack_from("<H", body)[0])
        if sink is not None:
            sink.heads.append(body[:22])
            sink.data.append(body[22:])

    # -- resynchronisation ---------------------------------------------------------------

    def resync(self, start: int, limit: int) -> int | None:
        """The first offset ≥ ``start`` where a record can be read: an indexed offset, or a
        record that parses and is followed by a plausible record header."""
        k = bisect.bisect_left(self.known_at, start)
        indexed = self.known_at[k] if k < len(self.known_at) else None
        for m in _CANDIDATE.finditer(self.data, start, limit):
            q = m.start()
            if indexed is not None and indexed <= q:
                return indexed
            if self.readable(q, limit):
                return q
        return indexed

    def readable(self, q: int, limit: int) -> bool:
        """A record at ``q`` parses (a chunk: and checks) and a record header follows it."""
        op, length = struct.unpack_from("<BQ", self.data, q)
        end = q + 9 + length
        if end > limit or op == Op.HEADER:
            return False
        try:
            self.parse(op, self.view[q + 9 : end])
        except _Bad:
            return False
        if op in (Op.CHUNK, Op.DATA_END) or end == limit:
            return True
        if end + 9 > limit:
            return False
        nop, nlen = struct.unpack_from("<BQ", self.data, end)
        return nop in DATA_RECORDS and end + 9 + nlen <= limit
