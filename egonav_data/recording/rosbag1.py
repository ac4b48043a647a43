"""ROS 1 bags (format 2.0), librealsense rs-record bags included, read record by record.

Like the MCAP reader, a scan of our own: a bag whose recorder died (no index at the end) still
gives every message before the cut, and `fetch` re-opens only the chunks it needs.

Messages come out in time order whatever order the bag keeps them in (a writer may write them
as they arrive): each chunk's messages are sorted, and where the chunks' time spans (from the
index's chunk infos, or from the scan for topics where the bag has no index) overlap or lie
out of file order, the chunks are read in the order of their start times and their messages
merged.
"""

from __future__ import annotations

import bz2
import struct
from collections import defaultdict
from collections.abc import Collection, Hashable, Iterable, Iterator
from pathlib import Path
from typing import cast

import lz4.frame

from ..errors import RecordingError
from ..types import RawMessage, TopicInfo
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

MAGIC = b"#ROSBAG V2.0\n"
OP_MSG, OP_BAG_HEADER, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 2, 3, 4, 5, 6, 7
_U32 = struct.Struct("<I")
_MAX_RECORD = 1 << 32
_Record = tuple[int, int, int, dict[str, memoryview | bytes], memoryview]
"""(op, chunk_pos or -1, record_offset, header, data) of one record."""


def _fields(buf: memoryview | bytes, start: int, end: int) -> dict[str, memoryview | bytes]:
    """A record header: `len name=value` fields."""
    out: dict[str, memoryview | bytes] = {}
    o = start
    while o + 4 <= end:
        (n,) = _U32.unpack_from(buf, o)
        o += 4
        field = buf[o : o + n]
        o += n
        eq = bytes(field[:64]).find(b"=")
        if eq < 0:
            raise ValueError("header field without '='")
        out[bytes(field[:eq]).decode()] = field[eq + 1 :]
    return out


def _time(field: memoryview | bytes) -> int:
    """A bag `time` field (sec, nsec) in ns."""
    sec, nsec = struct.unpack("<II", bytes(field))
    return int(sec) * 1_000_000_000 + int(nsec)


def _pair(loc: Hashable) -> tuple[int, int]:
    """A locator of this reader: (chunk offset or -1, record offset)."""
    pair = cast(tuple[int, int], loc)
    return int(pair[0]), int(pair[1])


class Ros1BagRecording(ScanningRecording):
    """One ROS 1 `.bag` file."""

    format = "rosbag1"

    def __init__(self, path: Path, threaded_hash: bool = True) -> None:
        self.path = path
        self.warnings: list[str] = []
        self._size = path.stat().st_size
        self._fh = HashingFile(path, threaded_hash)
        if self._fh.read(len(MAGIC)) != MAGIC:
            self._fh.close()
            raise RecordingError(
                f"{path} is not a ROS 1 bag of format 2.0 (bad magic line); "
                "bags of format 1.2 need `rosbag reindex`/`rosbag fix` first"
            )
        self._conns: dict[int, tuple[str, str]] = {}
        self._defs: dict[str, str] = {}
        self._topics: list[TopicInfo] | None = None
        self._spans: list[ChunkSpan] | None = None
        """The chunks' time spans: from the index's chunk infos, else from the topics scan."""
        self._loose = False
        """Whether messages lie outside chunks (no writer does that; read then as they lie)."""

    def close(self) -> None:
        self._fh.close()

    def sha256(self) -> str:
        return self._fh.hexdigest()

    def _read_record(self, pos: int) -> tuple[dict[str, memoryview | bytes], bytes] | None:
        fh = self._fh
        fh.seek(pos)
        raw = fh.read(4)
        if len(raw) < 4:
            return None
        (hlen,) = _U32.unpack(raw)
        if hlen > _MAX_RECORD or pos + 4 + hlen + 4 > self._size:
            return None
        header = fh.read(hlen)
        (dlen,) = _U32.unpack(fh.read(4))
        if pos + 8 + hlen + dlen > self._size:
            return None
        return _fields(header, 0, hlen), fh.read(dlen)

    def _register(self, h: dict[str, memoryview | bytes], data: memoryview | bytes) -> None:
        (conn,) = _U32.unpack(bytes(h["conn"]))
        inner = _fields(data, 0, len(data))
        topic = bytes(h.get("topic", inner.get("topic", b""))).decode()
        msgtype = bytes(inner.get("type", b"")).decode()
        self._conns[conn] = (topic, normalize_msgtype(msgtype))
        if "message_definition" in inner:
            text = bytes(inner["message_definition"]).decode("utf-8", "replace")
            self._defs[normalize_msgtype(msgtype)] = text

    @staticmethod
    def _decompress(h: dict[str, memoryview | bytes], data: bytes) -> bytes:
        kind = bytes(h.get("compression", b"none")).decode()
        if kind == "none":
            return data
        if kind == "bz2":
            return bz2.decompress(data)
        if kind == "lz4":
            return lz4.frame.decompress(data)
        raise RecordingError(f"bag chunk compression {kind!r} is not supported (none, bz2, lz4)")

    def _scan(self) -> Iterator[_Record]:
        """Every record, chunks opened: (op, chunk_pos, record_offset, header, data)."""
        for batch in self._batches():
            yield from batch

    def _batches(self) -> Iterator[list[_Record]]:
        """The records of `_scan` in file order: a chunk's all at once, others one by one."""
        pos = len(MAGIC)
        while pos < self._size:
            try:
                rec = self._read_record(pos)
                if rec is None:
                    raise ValueError("record runs past the end of the file")
                h, data = rec
                op = bytes(h["op"])[0]
            except (ValueError, KeyError, struct.error):
                self.warn(
                    f"{self.path}: truncated or corrupt at byte {pos} of {self._size}; "
                    "kept every message before it"
                )
                return
            size = 8 + sum(4 + len(k) + 1 + len(v) for k, v in h.items()) + len(data)
            if op == OP_CHUNK:
                batch = self._open_chunk(h, data, pos)
                if batch is not None:
                    yield batch
            elif op in (OP_CONNECTION, OP_MSG):
                yield [(op, -1, pos, h, memoryview(data))]
            pos += size

    def _open_chunk(
        self, h: dict[str, memoryview | bytes], data: bytes, pos: int
    ) -> list[_Record] | None:
        """A chunk record's records; None (with a warning) for a chunk that cannot be read."""
        try:
            return list(self._inner(self._decompress(h, data), pos))
        except RecordingError:
            raise
        except Exception as exc:
            self.warn(f"{self.path}: chunk at byte {pos} is corrupt ({exc})")
            return None

    def _chunk_at(self, span: ChunkSpan) -> list[_Record]:
        """The records of the chunk the index names, read from where it lies."""
        self._fh.goto(span.offset)
        try:
            rec = self._read_record(span.offset)
        except (ValueError, struct.error):
            rec = None
        if rec is None or bytes(rec[0].get("op", b"\0"))[0] != OP_CHUNK:
            self.warn(
                f"{self.path}: the index names a chunk at byte {span.offset}, but none is there"
            )
            return []
        return self._open_chunk(rec[0], rec[1], span.offset) or []

    def _inner(
        self, buf: bytes, chunk_pos: int
    ) -> Iterator[tuple[int, int, int, dict[str, memoryview | bytes], memoryview]]:
        mv, o, n = memoryview(buf), 0, len(buf)
        while o + 4 <= n:
            rec_off = o
            (hlen,) = _U32.unpack_from(mv, o)
            if o + 8 + hlen > n:
                self.warn(f"{self.path}: chunk at byte {chunk_pos} ends mid-record")
                return
            h = _fields(mv, o + 4, o + 4 + hlen)
            o += 4 + hlen
            (dlen,) = _U32.unpack_from(mv, o)
            o += 4
            if o + dlen > n:
                self.warn(f"{self.path}: chunk at byte {chunk_pos} ends mid-record")
                return
            yield bytes(h["op"])[0], chunk_pos, rec_off, h, mv[o : o + dlen]
            o += dlen

    # ---------------------------------------------------------------- public
    def _topics_quick(self) -> list[TopicInfo] | None:
        rec = self._read_record(len(MAGIC))
        if rec is None or bytes(rec[0].get("op", b"\0"))[0] != OP_BAG_HEADER:
            return None
        h, _ = rec
        (index_pos,) = struct.unpack("<Q", bytes(h["index_pos"]))
        if index_pos == 0 or index_pos >= self._size:
            return None
        counts: dict[int, int] = defaultdict(int)
        spans: list[ChunkSpan] = []
        bad_info = False
        pos = index_pos
        while pos < self._size:
            rec = self._read_record(pos)
            if rec is None:
                return None
            h, data = rec
            op = bytes(h["op"])[0]
            if op == OP_CONNECTION:
                self._register(h, data)
            elif op == OP_CHUNK_INFO:
                for i in range(0, len(data), 8):
                    conn, cnt = struct.unpack_from("<II", data, i)
                    counts[conn] += cnt
                try:
                    (chunk_pos,) = struct.unpack("<Q", bytes(h["chunk_pos"]))
                    start, end = _time(h["start_time"]), _time(h["end_time"])
                    spans.append(ChunkSpan(chunk_pos, start, end))
                except (KeyError, struct.error):
                    bad_info = True
            pos += 8 + sum(4 + len(k) + 1 + len(v) for k, v in h.items()) + len(data)
        if not self._conns:
            return None
        # chunk infos without their times: the chunks' order is known nowhere
        self._spans, self._loose = (None, True) if bad_info else (spans, False)
        return self._topic_list(counts)

    def _topics_by_scan(self) -> list[TopicInfo]:
        counts: dict[int, int] = defaultdict(int)
        spans: list[ChunkSpan] = []
        self._loose = False
        for batch in self._batches():
            times = []
            for op, chunk_pos, _r, h, data in batch:
                if op == OP_CONNECTION:
                    self._register(h, data)
                    continue
                counts[_U32.unpack(bytes(h["conn"]))[0]] += 1
                times.append(_time(h["time"]))
                self._loose = self._loose or chunk_pos < 0
            if batch and batch[0][1] >= 0 and times:
                spans.append(ChunkSpan(batch[0][1], min(times), max(times)))
        self._spans = spans
        return self._topic_list(counts)

    def _topic_list(self, counts: dict[int, int]) -> list[TopicInfo]:
        merged: dict[str, TopicInfo] = {}
        for conn, (topic, msgtype) in sorted(self._conns.items()):
            prev = merged.get(topic)
            n = counts.get(conn, 0) + (prev.count or 0 if prev else 0)
            merged[topic] = TopicInfo(topic, msgtype, "ros1", n)
        return list(merged.values())

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        self.topics()  # the connections, and the chunks' time spans
        wanted = None if topics is None else set(topics)
        if self._spans is None or self._loose:
            window = ReorderWindow()
            for batch in self._batches():
                for msg in by_log_time(self._batch_messages(batch, wanted)):
                    yield from window.push(msg)
            yield from window.drain()
            if window.late:
                self.warn(
                    f"{self.path}: {window.late} message(s) lie more than "
                    f"{window.window_ns / 1e9:g} s out of time order where the bag gives no "
                    "chunk times; they were read late. `rosbag reindex` rebuilds its index"
                )
        elif chunks_in_time_order(self._spans):
            for batch in self._batches():
                yield from by_log_time(self._batch_messages(batch, wanted))
        else:
            yield from merge_chunks(
                self._spans, lambda span: self._batch_messages(self._chunk_at(span), wanted)
            )

    def _batch_messages(self, batch: list[_Record], wanted: set[str] | None) -> list[RawMessage]:
        """The wanted messages of a batch of records (connections registered)."""
        out: list[RawMessage] = []
        for op, chunk_pos, rec_off, h, data in batch:
            if op == OP_CONNECTION:
                self._register(h, data)
                continue
            msg = self._message(h, data, (chunk_pos, rec_off), wanted)
            if msg is not None:
                out.append(msg)
        return out

    def _message(
        self,
        h: dict[str, memoryview | bytes],
        data: memoryview,
        loc: tuple[int, int],
        wanted: set[str] | None,
    ) -> RawMessage | None:
        (conn,) = _U32.unpack(bytes(h["conn"]))
        info = self._conns.get(conn)
        if info is None or (wanted is not None and info[0] not in wanted):
            return None
        return RawMessage(info[0], info[1], _time(h["time"]), data, "ros1", loc)

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]:
        by_chunk: dict[int, list[int]] = defaultdict(list)
        for loc in locators:
            chunk_pos, rec_off = _pair(loc)
            by_chunk[chunk_pos].append(rec_off)
        if not self._conns:
            self.topics()
        for chunk_pos in sorted(by_chunk):
            if chunk_pos < 0:
                for rec_off in sorted(by_chunk[chunk_pos]):
                    rec = self._read_record(rec_off)
                    if rec is not None:
                        msg = self._message(rec[0], memoryview(rec[1]), (-1, rec_off), None)
                        if msg is not None:
                            yield msg
                continue
            rec = self._read_record(chunk_pos)
            if rec is None:
                continue
            try:
                buf = self._decompress(rec[0], rec[1])
            except RecordingError:
                raise
            except Exception as exc:
                yield from self._lost_chunk(chunk_pos, sorted(by_chunk[chunk_pos]), exc)
                continue
            wanted_offsets = set(by_chunk[chunk_pos])
            for op, _cp, rec_off, h, data in self._inner(buf, chunk_pos):
                if op == OP_MSG and rec_off in wanted_offsets:
                    msg = self._message(h, data, (chunk_pos, rec_off), None)
                    if msg is not None:
                        yield msg
