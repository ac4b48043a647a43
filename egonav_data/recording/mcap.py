"""MCAP files (ROS 2 CDR or ROS 1 messages), read record by record.

A sequential scan rather than the summary-driven reader, so that a file cut short (a recorder
killed mid-write) still yields every message before the cut, and so that each message comes
with the offset of its chunk: `fetch` later decompresses only the chunks it needs.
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
from .base import HashingFile, ScanningRecording, normalize_msgtype

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
)
OP_STATISTICS, OP_DATA_END = 0x0B, 0x0F
_U8_U64 = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_CHUNK_HEAD = struct.Struct("<QQQI")  # start, end, uncompressed size, crc
_ENCODINGS: dict[str, MessageEncoding] = {"cdr": "cdr", "ros1": "ros1"}
_MAX_RECORD = 1 << 34  # a length beyond 16 GiB is corruption, not data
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
    __slots__ = ("encoding", "msgtype", "topic")

    def __init__(self, topic: str, msgtype: str, encoding: MessageEncoding | None) -> None:
        self.topic, self.msgtype, self.encoding = topic, msgtype, encoding


class McapRecording(ScanningRecording):
    """One `.mcap` file. Schemas named `pkg/msg/Type` (ROS 2) or `pkg/Type` (ROS 1)."""

    format = "mcap"

    def __init__(self, path: Path, threaded_hash: bool = True) -> None:
        self.path = path
        self.warnings: list[str] = []
        self._size = path.stat().st_size
        self._fh = HashingFile(path, threaded_hash)
        if self._fh.read(8) != MAGIC:
            self._fh.close()
            raise RecordingError(f"{path} is not an MCAP file (bad magic bytes)")
        self._schemas: dict[int, tuple[str, str]] = {}
        self._defs: dict[str, str] = {}
        self._channels: dict[int, _Channel] = {}
        self._topics: list[TopicInfo] | None = None
        self._zstd = zstandard.ZstdDecompressor()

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
            self._schemas[sid] = (name, enc)
            (n,) = struct.unpack_from("<I", buf, o)
            if enc in ("ros2msg", "ros1msg"):
                text = bytes(buf[o + 4 : o + 4 + n]).decode("utf-8", "replace")
                self._defs[normalize_msgtype(name)] = text
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, off)
            topic, o = _string(buf, off + 4)
            menc, _ = _string(buf, o)
            name, _senc = self._schemas.get(sid, ("", ""))
            self._channels[cid] = _Channel(topic, normalize_msgtype(name), _ENCODINGS.get(menc))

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

    def _scan(
        self, lazy: Callable[[int], bool] | None = None
    ) -> Iterator[tuple[int, int, int, memoryview | bytes, int, int]]:
        """Every record, chunks opened: (op, chunk_offset, record_offset, buffer, start, end).

        chunk_offset is -1 for records outside chunks. Stops with a warning at a cut or at
        corruption, having yielded everything before it. `lazy(channel_id)` marks messages of
        which only the first PEEK_BYTES of payload are wanted: compressed chunks are then
        decompressed as a stream, and not at all past such a message that ends the chunk.
        """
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
                content = fh.read(length)
                try:
                    stream = self._chunk_stream(content) if lazy is not None else None
                    if stream is None or lazy is None:
                        records, _ = self._chunk_records(content)
                        yield from self._inner(records, pos)
                    else:
                        # whole chunks or nothing: a chunk that breaks off midway is left out
                        yield from list(self._inner_lazy(stream, pos, lazy))
                except RecordingError:
                    raise
                except Exception as exc:
                    self.warn(f"{self.path}: chunk at byte {pos} is corrupt ({exc}); skipped it")
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                content = fh.read(length)
                yield op, -1, pos, content, 0, length
            elif op in (OP_DATA_END, OP_FOOTER):
                return
            else:
                fh.read(length)  # read, not seek: the file hashes itself as it is read
            pos += 9 + length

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
        has_stats = False
        o = 0
        while o + 9 <= len(summary):
            op, length = _U8_U64.unpack_from(summary, o)
            self._register(op, summary, o + 9)
            if op == OP_STATISTICS:
                has_stats = True
                base = o + 9 + 8 + 2 + 4 * 4 + 16
                (maplen,) = struct.unpack_from("<I", summary, base)
                p = base + 4
                while p < base + 4 + maplen:
                    cid, cnt = struct.unpack_from("<HQ", summary, p)
                    counts[cid] = cnt
                    p += 10
            o += 9 + length
        if not self._channels or any(ch.msgtype == "" for ch in self._channels.values()):
            return None  # a summary without its schemas (they are optional): scan instead
        return self._topic_list(counts, complete=has_stats)

    def _topics_by_scan(self) -> list[TopicInfo]:
        counts: dict[int, int] = defaultdict(int)
        for op, _c, _r, buf, start, _end in self._scan():
            if op == OP_MESSAGE:
                counts[struct.unpack_from("<H", buf, start)[0]] += 1
            else:
                self._register(op, buf, start)
        return self._topic_list(counts, complete=True)

    def _topic_list(self, counts: dict[int, int], complete: bool) -> list[TopicInfo]:
        """Topics with message counts; `complete`: a channel not counted has none."""
        seen: dict[str, TopicInfo] = {}
        for cid, ch in sorted(self._channels.items()):
            n = counts.get(cid, 0 if complete else None)
            prev = seen.get(ch.topic)
            if prev is not None and prev.count is not None and n is not None:
                n += prev.count
            seen[ch.topic] = TopicInfo(ch.topic, ch.msgtype, ch.encoding or "native", n)
        return list(seen.values())

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        wanted = None if topics is None else set(topics)
        peeked = set(peek)
        channels = self._channels

        def lazy(cid: int) -> bool:
            ch = channels.get(cid)
            return ch is not None and (
                ch.topic in peeked or (wanted is not None and ch.topic not in wanted)
            )

        for op, chunk_pos, rec_off, buf, start, end in self._scan(lazy if peeked else None):
            if op != OP_MESSAGE:
                self._register(op, buf, start)
                continue
            cid, _seq, log_time, _pub = _MSG_HEAD.unpack_from(buf, start)
            ch = self._channels.get(cid)
            if ch is None or ch.encoding is None or (wanted is not None and ch.topic not in wanted):
                continue
            loc = (chunk_pos, rec_off) if chunk_pos >= 0 else (-1, rec_off)
            data = buf[start + _MSG_HEAD.size : end]
            yield RawMessage(ch.topic, ch.msgtype, log_time, data, ch.encoding, loc)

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
        ch = self._channels[cid]
        data = memoryview(buf)[start + _MSG_HEAD.size : end]
        return RawMessage(ch.topic, ch.msgtype, log_time, data, ch.encoding or "native", loc)
