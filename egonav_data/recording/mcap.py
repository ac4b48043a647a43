"""MCAP files (ROS 2 CDR, ROS 1, and Foxglove protobuf or JSON messages), read record by record.

A scan of our own rather than the summary-driven reader, so that a file cut short (a recorder
killed mid-write) still yields every message before the cut, and so that each message comes
with the offset of its chunk: `fetch` later decompresses only the chunks it needs.

MCAP does not require messages in time order. Messages come out in log-time order all the
same: each chunk's messages are sorted, and where the chunks' time spans (from the chunk
indexes, or from a scan where the file has none) overlap or lie out of file order, the chunks
are read in the order of their start times and their messages merged. Messages outside
chunks (a file written without chunking, which indexes no times) pass through a bounded
reorder window.
"""

from __future__ import annotations

import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Collection, Hashable, Iterable, Iterator
from pathlib import Path
from typing import Any, cast

import lz4.frame
import zstandard

from ..errors import RecordingError
from ..types import MessageEncoding, RawMessage, TopicInfo
from .base import (
    ChunkSpan,
    HashingFile,
    ReorderWindow,
    ScanningRecording,
    by_log_time,
    chunks_in_time_order,
    merge_chunks,
    normalize_msgtype,
)
from .foxglove import (
    READABLE_ENCODINGS,
    EncodedMessage,
    SchemaCodec,
    codec_for,
    codec_for_ros,
    ros_schema,
)

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_CHUNK_INDEX, OP_STATISTICS, OP_DATA_END = 0x08, 0x0B, 0x0F
_U8_U64 = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_ENCODINGS: dict[str, MessageEncoding] = {"cdr": "cdr", "ros1": "ros1"}
_MAX_RECORD = 1 << 34  # a length beyond 16 GiB is corruption, not data
_Record = tuple[int, int, int, memoryview | bytes, int, int]
"""(op, chunk_offset or -1, record_offset, buffer, start, end) of one record."""
PEEK_BYTES = 4096
"""How much of a peeked message's payload `messages(peek=...)` gives: enough for any header."""


def _string(buf: memoryview | bytes, off: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, off)
    off += 4
    return bytes(buf[off : off + n]).decode("utf-8", "replace"), off + n


def _pair(loc: Hashable) -> tuple[int, int]:
    """A locator of this reader: (chunk offset or -1, record offset)."""
    pair = cast(tuple[int, int], loc)
    return int(pair[0]), int(pair[1])


_SKIP_BUFFER = memoryview(bytearray(1 << 20))


class _ChunkStream:
    """The records of one compressed chunk, decompressed only as far as they are read."""

    def __init__(self, size: int, zstd: Any = None, lz4_data: memoryview | None = None) -> None:
        self.size = size
        self._zstd = zstd
        self._lz4 = lz4.frame.LZ4FrameDecompressor() if lz4_data is not None else None
        self._lz4_input: bytes | memoryview = lz4_data if lz4_data is not None else b""

    def read(self, n: int) -> bytes:
        parts, got = [], 0
        while got < n:
            if self._zstd is not None:
                part = self._zstd.read(n - got)
            else:
                assert self._lz4 is not None
                part = self._lz4.decompress(self._lz4_input, max_length=n - got)
                self._lz4_input = b""
            if not part:
                raise ValueError("chunk ends before its stated size")
            parts.append(part)
            got += len(part)
        return parts[0] if len(parts) == 1 else b"".join(parts)

    def skip(self, n: int) -> None:
        """Decompress and drop n bytes (into one reused buffer: no allocation per call)."""
        if self._zstd is None:
            while n > 0:
                step = min(n, 1 << 20)
                self.read(step)
                n -= step
            return
        view = _SKIP_BUFFER
        while n > 0:
            got = self._zstd.readinto(view[: min(n, len(view))])
            if not got:
                raise ValueError("chunk ends before its stated size")
            n -= got


class _Channel:
    """encoding: cdr or ros1, else None; codec: for protobuf and JSON channels (their messages
    go on as `native` EncodedMessage payloads); neither: a channel we cannot read."""

    __slots__ = ("codec", "encoding", "message_encoding", "msgtype", "schema_id", "topic")

    def __init__(
        self,
        topic: str,
        msgtype: str,
        encoding: MessageEncoding | None,
        codec: SchemaCodec | None,
        message_encoding: str,
        schema_id: int,
    ) -> None:
        self.topic, self.msgtype, self.encoding, self.codec = topic, msgtype, encoding, codec
        self.message_encoding, self.schema_id = message_encoding, schema_id

    @property
    def readable(self) -> bool:
        return self.encoding is not None or self.codec is not None


class McapRecording(ScanningRecording):
    """One `.mcap` file. Schemas named `pkg/msg/Type` (ROS 2) or `pkg/Type` (ROS 1), and
    Foxglove schemas (`foxglove.PoseInFrame`, ...) in protobuf or JSON."""

    format = "mcap"

    def __init__(self, path: Path, threaded_hash: bool = True) -> None:
        self.path = path
        self.warnings: list[str] = []
        self._size = path.stat().st_size
        self._fh = HashingFile(path, threaded_hash)
        if self._fh.read(8) != MAGIC:
            self._fh.close()
            raise RecordingError(f"{path} is not an MCAP file (bad magic bytes)")
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._defs: dict[str, str] = {}
        self._channels: dict[int, _Channel] = {}
        self._topics: list[TopicInfo] | None = None
        self._zstd = zstandard.ZstdDecompressor()
        self._spans: list[ChunkSpan] | None = None
        """The chunks' time spans: from the chunk indexes, else from the scan for topics."""
        self._loose = False
        """Whether messages lie outside chunks (their times are indexed nowhere)."""
        self._message_count: int | None = None
        """All messages of the file, where its statistics say."""
        self._bad_chunks = 0

    def close(self) -> None:
        self._fh.close()

    def sha256(self) -> str:
        return self._fh.hexdigest()

    # ---------------------------------------------------------------- records
    def _register(self, op: int, buf: memoryview | bytes, off: int) -> None:
        if op == OP_SCHEMA:
            (sid,) = struct.unpack_from("<H", buf, off)
            name, o = _string(buf, off + 2)
            enc, o = _string(buf, o)
            (n,) = struct.unpack_from("<I", buf, o)
            data = bytes(buf[o + 4 : o + 4 + n])
            text_schema = enc in ("ros2msg", "ros2idl", "ros1msg")
            self._schemas[sid] = (name, enc, b"" if text_schema else data)
            if text_schema:
                self._defs[normalize_msgtype(name)] = data.decode("utf-8", "replace")
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, off)
            prev = self._channels.get(cid)
            if prev is not None and prev.schema_id == sid and (prev.msgtype or sid == 0):
                return  # the same channel again (in the summary, in a later chunk)
            topic, o = _string(buf, off + 4)
            menc, _ = _string(buf, o)
            name, senc, data = self._schemas.get(sid, ("", "", b""))
            encoding = _ENCODINGS.get(menc)
            msgtype = normalize_msgtype(name)
            codec = None if encoding is not None else codec_for(menc, name, senc, data)
            schema = ros_schema(msgtype) if menc == "cdr" else None
            if schema is not None:  # ROS 2's foxglove_msgs: read as the Foxglove schema
                encoding, msgtype = None, schema
                codec = codec_for_ros(name, self._defs.get(normalize_msgtype(name), ""))
            self._channels[cid] = _Channel(topic, msgtype, encoding, codec, menc, sid)

    def _decompress(self, compression: str, data: memoryview, size: int) -> bytes:
        if compression == "":
            return bytes(data)
        if compression == "zstd":
            return self._zstd.decompress(data, max_output_size=size)
        if compression == "lz4":
            return lz4.frame.decompress(data)
        raise RecordingError(
            f"{self.path}: chunk compression {compression!r} is not supported (zstd, lz4, none)"
        )

    def _chunk_records(self, content: bytes) -> tuple[bytes, int]:
        """Decompressed records of a chunk record's content, and where they start (0)."""
        mv = memoryview(content)
        _start, _end, size, crc = _CHUNK_HEAD.unpack_from(mv, 0)
        compression, o = _string(mv, _CHUNK_HEAD.size)
        (n,) = struct.unpack_from("<Q", mv, o)
        records = self._decompress(compression, mv[o + 8 : o + 8 + n], size)
        if crc and zlib.crc32(records) != crc:
            raise ValueError("its CRC does not match its content")
        return records, 0

    def _scan(self, lazy: Callable[[int], bool] | None = None) -> Iterator[_Record]:
        """Every record, chunks opened: (op, chunk_offset, record_offset, buffer, start, end).

        chunk_offset is -1 for records outside chunks. Stops with a warning at a cut or at
        corruption, having yielded everything before it. `lazy(channel_id)` marks messages of
        which only the first PEEK_BYTES of payload are wanted: compressed chunks are then
        decompressed as a stream, and not at all past such a message that ends the chunk.
        """
        for batch in self._batches(lazy):
            yield from batch

    def _batches(self, lazy: Callable[[int], bool] | None = None) -> Iterator[list[_Record]]:
        """The records of `_scan` in file order: a chunk's all at once, others one by one."""
        fh, pos = self._fh, 8
        fh.seek(pos)
        while True:
            head = fh.read(9)
            if len(head) == 0:
                self.warn(f"{self.path}: file ends without a footer (truncated?)")
                return
            if len(head) < 9:
                self._cut(pos)
                return
            op, length = _U8_U64.unpack(head)
            if length > _MAX_RECORD or pos + 9 + length > self._size:
                self._cut(pos)
                return
            if op == OP_CHUNK:
                batch = self._open_chunk(fh.read(length), pos, lazy)
                if batch is not None:
                    yield batch
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                content = fh.read(length)
                yield [(op, -1, pos, content, 0, length)]
            elif op in (OP_DATA_END, OP_FOOTER):
                return
            else:
                fh.read(length)  # read, not seek: the file hashes itself as it is read
            pos += 9 + length

    def _open_chunk(
        self, content: bytes, pos: int, lazy: Callable[[int], bool] | None
    ) -> list[_Record] | None:
        """A chunk record's records; None (with a warning) for a chunk that cannot be read."""
        try:
            stream = self._chunk_stream(content) if lazy is not None else None
            if stream is None or lazy is None:
                records, _ = self._chunk_records(content)
                return list(self._inner(records, pos))
            # whole chunks or nothing: a chunk that breaks off midway is left out
            return list(self._inner_lazy(stream, pos, lazy))
        except RecordingError:
            raise
        except Exception as exc:
            self._bad_chunks += 1
            self.warn(f"{self.path}: chunk at byte {pos} is corrupt ({exc}); skipped it")
            return None

    def _chunk_at(self, span: ChunkSpan, lazy: Callable[[int], bool] | None) -> list[_Record]:
        """The records of the chunk an index names, read from where it lies."""
        fh, pos = self._fh, span.offset
        fh.goto(pos)
        head = fh.read(9)
        op, length = _U8_U64.unpack(head) if len(head) == 9 else (0, 0)
        if op != OP_CHUNK or length > _MAX_RECORD or pos + 9 + length > self._size:
            self.warn(f"{self.path}: the index names a chunk at byte {pos}, but none is there")
            return []
        return self._open_chunk(fh.read(length), pos, lazy) or []

    def _inner(
        self, records: bytes, chunk_pos: int
    ) -> Iterator[tuple[int, int, int, memoryview | bytes, int, int]]:
        mv, o, n = memoryview(records), 0, len(records)
        while o + 9 <= n:
            op, length = _U8_U64.unpack_from(mv, o)
            start, end = o + 9, o + 9 + length
            if end > n:
                self.warn(f"{self.path}: chunk at byte {chunk_pos} ends mid-record")
                return
            yield op, chunk_pos, o, mv, start, end
            o = end

    def _chunk_stream(self, content: bytes) -> _ChunkStream | None:
        """A streaming reader of a compressed chunk's records; None for uncompressed ones."""
        mv = memoryview(content)
        _start, _end, size, _crc = _CHUNK_HEAD.unpack_from(mv, 0)
        compression, o = _string(mv, _CHUNK_HEAD.size)
        (n,) = struct.unpack_from("<Q", mv, o)
        data = mv[o + 8 : o + 8 + n]
        if compression == "zstd":
            return _ChunkStream(size, zstd=self._zstd.stream_reader(data))
        if compression == "lz4":
            return _ChunkStream(size, lz4_data=data)
        return None

    def _inner_lazy(
        self, stream: _ChunkStream, chunk_pos: int, lazy: Callable[[int], bool]
    ) -> Iterator[tuple[int, int, int, memoryview | bytes, int, int]]:
        pos, size = 0, stream.size
        while pos + 9 <= size:
            head = stream.read(9)
            op, length = _U8_U64.unpack(head)
            end = pos + 9 + length
            if end > size:
                self.warn(f"{self.path}: chunk at byte {chunk_pos} ends mid-record")
                return
            if op == OP_MESSAGE and length >= _MSG_HEAD.size:
                mhead = stream.read(_MSG_HEAD.size)
                (cid,) = struct.unpack_from("<H", mhead, 0)
                payload = length - _MSG_HEAD.size
                if lazy(cid) and payload > PEEK_BYTES:
                    data = mhead + stream.read(PEEK_BYTES)
                    yield op, chunk_pos, pos, data, 0, len(data)
                    if end == size:
                        return  # the rest of the chunk is this payload: never decompressed
                    stream.skip(payload - PEEK_BYTES)
                else:
                    data = mhead + stream.read(payload)
                    yield op, chunk_pos, pos, data, 0, length
            else:
                content = stream.read(length)
                if op in (OP_SCHEMA, OP_CHANNEL):
                    self._register(op, content, 0)  # later records of this chunk need it
                yield op, chunk_pos, pos, content, 0, length
            pos = end

    def _cut(self, pos: int) -> None:
        self.warn(
            f"{self.path}: truncated or corrupt at byte {pos} of {self._size}; "
            "kept every message before it"
        )

    # ---------------------------------------------------------------- public
    def _topics_quick(self) -> list[TopicInfo] | None:
        fh, size = self._fh, self._size
        if size < 8 + 9 + 20 + 8:
            return None
        fh.seek(size - 8 - 9 - 20)
        tail = fh.read(9 + 20 + 8)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER:
            return None
        summary_start, _offsets, _crc = struct.unpack_from("<QQI", tail, 9)
        if summary_start == 0 or summary_start >= size:
            return None
        fh.seek(summary_start)
        summary = fh.read(size - 8 - 9 - 20 - summary_start)
        counts: dict[int, int] = {}
        spans: list[ChunkSpan] = []
        has_stats = False
        o = 0
        while o + 9 <= len(summary):
            op, length = _U8_U64.unpack_from(summary, o)
            self._register(op, summary, o + 9)
            if op == OP_CHUNK_INDEX:
                start, end, offset = struct.unpack_from("<QQQ", summary, o + 9)
                spans.append(ChunkSpan(offset, start, end))
            elif op == OP_STATISTICS:
                has_stats = True
                (self._message_count,) = struct.unpack_from("<Q", summary, o + 9)
                base = o + 9 + 8 + 2 + 4 * 4 + 16
                (maplen,) = struct.unpack_from("<I", summary, base)
                p = base + 4
                while p < base + 4 + maplen:
                    cid, cnt = struct.unpack_from("<HQ", summary, p)
                    counts[cid] = cnt
                    p += 10
            o += 9 + length
        if not self._channels or any(
            ch.schema_id != 0 and ch.schema_id not in self._schemas
            for ch in self._channels.values()
        ):
            return None  # a summary without its schemas (they are optional): scan instead
        # without chunk indexes the chunks' times are known nowhere: read as the file lies
        self._spans, self._loose = (spans, False) if spans else (None, True)
        return self._topic_list(counts, complete=has_stats)

    def _topics_by_scan(self) -> list[TopicInfo]:
        counts: dict[int, int] = defaultdict(int)
        spans: list[ChunkSpan] = []
        self._loose = False
        for batch in self._batches():
            first, last = None, None
            for op, chunk_pos, _r, buf, start, _end in batch:
                if op != OP_MESSAGE:
                    self._register(op, buf, start)
                    continue
                cid, _seq, t, _pub = _MSG_HEAD.unpack_from(buf, start)
                counts[cid] += 1
                if chunk_pos < 0:
                    self._loose = True
                first = t if first is None else min(first, t)
                last = t if last is None else max(last, t)
            if batch and batch[0][1] >= 0 and first is not None and last is not None:
                spans.append(ChunkSpan(batch[0][1], first, last))
        self._spans = spans
        self._message_count = sum(counts.values())
        return self._topic_list(counts, complete=True)

    def _topic_list(self, counts: dict[int, int], complete: bool) -> list[TopicInfo]:
        """Topics with message counts; `complete`: a channel not counted has none.

        A channel in an encoding we cannot read is left out of the list and named in a
        warning with its message count. Protobuf and JSON topics are `native`: their
        payloads reach the decoder as `EncodedMessage` objects."""
        seen: dict[str, TopicInfo] = {}
        for cid, ch in sorted(self._channels.items()):
            n = counts.get(cid, 0 if complete else None)
            if not ch.readable:
                self._unreadable(ch, n)
                continue
            prev = seen.get(ch.topic)
            if prev is not None and prev.count is not None and n is not None:
                n += prev.count
            seen[ch.topic] = TopicInfo(ch.topic, ch.msgtype, ch.encoding or "native", n)
        return list(seen.values())

    def _unreadable(self, ch: _Channel, count: int | None) -> None:
        name, senc, _ = self._schemas.get(ch.schema_id, ("", "", b""))
        schema = f"schema {name!r} ({senc})" if name else "no schema"
        msgs = "an unknown number of messages" if count is None else f"{count} message(s)"
        how = (
            "a protobuf channel needs its schema as a protobuf FileDescriptorSet"
            if ch.message_encoding == "protobuf"
            else "convert it to one of those to use it"
        )
        self.warn(
            f"{self.path}: topic {ch.topic!r} ({msgs}, {schema}) has message encoding "
            f"{ch.message_encoding!r}, which cannot be read (readable: cdr, ros1, "
            f"{', '.join(READABLE_ENCODINGS)}); it is left out: {how}"
        )

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        self.topics()  # the channels, and where the file indexes them the chunks' times
        wanted = None if topics is None else set(topics)
        peeked = set(peek)
        channels = self._channels

        def lazy(cid: int) -> bool:
            """Protobuf and JSON payloads are never cut: their headers need the whole."""
            ch = channels.get(cid)
            return ch is not None and (
                (ch.topic in peeked and ch.codec is None)
                or (wanted is not None and ch.topic not in wanted)
            )

        use = lazy if peeked else None
        if self._spans is None or self._loose:
            yield from self._through_window(use, wanted)
        elif chunks_in_time_order(self._spans):
            for batch in self._batches(use):
                yield from by_log_time(self._batch_messages(batch, wanted))
        else:
            seen = 0

            def load(span: ChunkSpan) -> list[RawMessage]:
                nonlocal seen
                records = self._chunk_at(span, use)
                seen += sum(1 for r in records if r[0] == OP_MESSAGE)
                return self._batch_messages(records, wanted)

            yield from merge_chunks(self._spans, load)
            missing = (self._message_count or 0) - seen
            if missing > 0 and not self._bad_chunks:
                self.warn(
                    f"{self.path}: {missing} message(s) lie outside the chunks its index "
                    "names and were not read"
                )

    def _through_window(
        self, lazy: Callable[[int], bool] | None, wanted: set[str] | None
    ) -> Iterator[RawMessage]:
        """A file whose times are indexed nowhere: read as it lies, through a reorder window."""
        window = ReorderWindow()
        for batch in self._batches(lazy):
            for msg in by_log_time(self._batch_messages(batch, wanted)):
                yield from window.push(msg)
        yield from window.drain()
        if window.late:
            self.warn(
                f"{self.path}: {window.late} message(s) lie more than "
                f"{window.window_ns / 1e9:g} s out of time order in a file that indexes no "
                "message times; they were read late. Rewrite it (messages "
                "in chunks with chunk indexes, as the mcap writers do by default) to have "
                "them in order"
            )

    def _batch_messages(self, batch: list[_Record], wanted: set[str] | None) -> list[RawMessage]:
        """The wanted messages of a batch of records (the others registered)."""
        out: list[RawMessage] = []
        for op, chunk_pos, rec_off, buf, start, end in batch:
            if op != OP_MESSAGE:
                self._register(op, buf, start)
                continue
            cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, start)
            ch = self._channels.get(cid)
            if ch is None or not ch.readable or (wanted is not None and ch.topic not in wanted):
                continue
            data = buf[start + _MSG_HEAD.size : end]
            out.append(self._raw(ch, log_time, data, (chunk_pos, rec_off)))
        return out

    @staticmethod
    def _raw(
        ch: _Channel, log_time: int, data: memoryview | bytes, loc: tuple[int, int]
    ) -> RawMessage:
        if ch.codec is not None:
            return RawMessage(
                ch.topic, ch.msgtype, log_time, EncodedMessage(data, ch.codec), "native", loc
            )
        return RawMessage(ch.topic, ch.msgtype, log_time, data, ch.encoding or "native", loc)

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]:
        by_chunk: dict[int, list[int]] = defaultdict(list)
        for loc in locators:
            chunk_pos, rec_off = _pair(loc)
            by_chunk[chunk_pos].append(rec_off)
        if not self._channels:
            self.topics()
        for chunk_pos in sorted(by_chunk):
            offsets = sorted(by_chunk[chunk_pos])
            if chunk_pos < 0:
                for rec_off in offsets:
                    self._fh.seek(rec_off)
                    _op, length = _U8_U64.unpack(self._fh.read(9))
                    yield self._message_at(self._fh.read(length), 0, length, (-1, rec_off))
                continue
            self._fh.seek(chunk_pos)
            _op, length = _U8_U64.unpack(self._fh.read(9))
            try:
                records, _ = self._chunk_records(self._fh.read(length))
            except RecordingError:
                raise
            except Exception as exc:
                yield from self._lost_chunk(chunk_pos, offsets, exc)
                continue
            mv = memoryview(records)
            for rec_off in offsets:
                _op, rlen = _U8_U64.unpack_from(mv, rec_off)
                yield self._message_at(mv, rec_off + 9, rec_off + 9 + rlen, (chunk_pos, rec_off))

    def _message_at(
        self, buf: memoryview | bytes, start: int, end: int, loc: tuple[int, int]
    ) -> RawMessage:
        cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, start)
        return self._raw(
            self._channels[cid], log_time, memoryview(buf)[start + _MSG_HEAD.size : end], loc
        )
