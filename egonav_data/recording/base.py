"""What every recording reader offers, whatever the container."""

from __future__ import annotations

import hashlib
import heapq
import queue
import threading
from collections.abc import Callable, Collection, Hashable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from ..types import RawMessage, TopicInfo


@runtime_checkable
class Recording(Protocol):
    """An open recording: its topics, a streaming pass over its messages, and re-fetch by locator.

    Memory stays bounded by a few messages: `messages` streams, and `fetch` reads only the
    parts of the file that hold the asked-for messages.
    """

    path: Path
    format: str
    warnings: list[str]

    def topics(self) -> list[TopicInfo]: ...

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        """Messages of `topics` (all if None) in log-time order, whatever order the file keeps
        them in (within a bounded window where the file indexes no times: see
        `ReorderWindow`). For topics in `peek` a reader may give only the first few KiB of
        each payload (enough for headers): big images are then not decompressed on this
        pass."""
        ...

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]: ...

    def extras(self) -> RecordingExtras: ...

    def warn(self, message: str) -> None: ...

    def sha256(self) -> str:
        """The SHA-256 of the source (a file's bytes; a folder's files in sorted order)."""
        ...

    def definitions(self) -> dict[str, str]: ...

    def close(self) -> None: ...

    def __enter__(self) -> Recording: ...

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None: ...


@dataclass(frozen=True)
class RecordingExtras:
    """Facts a folder format knows that a bag would carry in messages.

    camera_extrinsic: (4, 4) T_B_C, or None; pose_period_s: the pose stream's nominal sample
    period where it is slow by nature (pedestrian tracks), widening the gap rule to 1.5 periods;
    multi_track: every pose topic is a separate track (one person each) of the same recording.
    """

    camera_extrinsic: NDArray[np.float64] | None = None
    pose_period_s: float | None = None
    multi_track: bool = False
    pose_only: bool = False
    """The format never has images (track and trajectory files)."""


@dataclass(frozen=True, slots=True)
class ChunkSpan:
    """One chunk of a file: its record's byte offset and its messages' log times (ns, both
    inclusive), as the file's index or a scan over it gives them."""

    offset: int
    start_ns: int
    end_ns: int


def chunks_in_time_order(spans: Sequence[ChunkSpan]) -> bool:
    """Whether reading the chunks in file order, each chunk's messages sorted, meets every
    message in time order: no chunk starts before one earlier in the file ends."""
    newest: int | None = None
    for span in sorted(spans, key=lambda s: s.offset):
        if newest is not None and span.start_ns < newest:
            return False
        newest = span.end_ns if newest is None else max(newest, span.end_ns)
    return True


def merge_chunks(
    spans: Sequence[ChunkSpan], load: Callable[[ChunkSpan], list[RawMessage]]
) -> Iterator[RawMessage]:
    """The messages of the chunks, in log-time order (ties by chunk, then as loaded).

    Chunks are loaded in the order of their start times, and a message goes on as soon as no
    chunk still to load can hold an earlier one: only the chunks whose time spans overlap the
    present are held, whatever the file's order (a chunk spanning the whole recording holds
    its own messages, not the file's)."""
    heap: list[tuple[int, int, int, RawMessage]] = []
    for rank, span in enumerate(sorted(spans, key=lambda s: (s.start_ns, s.offset))):
        while heap and heap[0][0] <= span.start_ns:
            yield heapq.heappop(heap)[3]
        for i, msg in enumerate(load(span)):
            heapq.heappush(heap, (msg.log_time_ns, rank, i, msg))
    while heap:
        yield heapq.heappop(heap)[3]


def by_log_time(messages: list[RawMessage]) -> list[RawMessage]:
    """The messages sorted by log time, ties in the order given (a no-op on sorted input)."""
    messages.sort(key=_log_time)
    return messages


def _log_time(msg: RawMessage) -> int:
    return msg.log_time_ns


REORDER_WINDOW_NS = 2_000_000_000
REORDER_MAX_BYTES = 128 << 20


class ReorderWindow:
    """Messages of a file that has no index of their times, put in time order within a
    bounded window: a message is held until one `window_ns` newer arrives, or until the held
    payloads pass `max_bytes` (then the oldest goes). A message that arrives behind one
    already let go is passed on late and counted in `late`."""

    def __init__(
        self, window_ns: int = REORDER_WINDOW_NS, max_bytes: int = REORDER_MAX_BYTES
    ) -> None:
        self.window_ns, self.max_bytes = window_ns, max_bytes
        self._heap: list[tuple[int, int, RawMessage]] = []
        self._count = 0
        self._bytes = 0
        self._newest: int | None = None
        self._released: int | None = None
        self.late = 0

    def push(self, msg: RawMessage) -> Iterator[RawMessage]:
        """Take one message; give back those that are now safe to pass on, oldest first."""
        t = msg.log_time_ns
        heapq.heappush(self._heap, (t, self._count, msg))
        self._count += 1
        self._bytes += _payload_size(msg)
        self._newest = t if self._newest is None else max(self._newest, t)
        horizon = self._newest - self.window_ns
        while self._heap and (self._heap[0][0] <= horizon or self._bytes > self.max_bytes):
            yield self._pop()

    def drain(self) -> Iterator[RawMessage]:
        """Every message still held, oldest first."""
        while self._heap:
            yield self._pop()

    def _pop(self) -> RawMessage:
        t, _k, msg = heapq.heappop(self._heap)
        self._bytes -= _payload_size(msg)
        if self._released is not None and t < self._released:
            self.late += 1
        else:
            self._released = t
        return msg


def _payload_size(msg: RawMessage) -> int:
    try:
        return len(msg.data)
    except TypeError:
        return 0


class RecordingBase:
    """Context-manager plumbing shared by the readers."""

    path: Path
    format: str
    warnings: list[str]

    def extras(self) -> RecordingExtras:
        return RecordingExtras()

    def sha256(self) -> str:
        return sha256_of(self.path)

    def warn(self, message: str) -> None:
        """Note a problem once, however many passes over the file meet it."""
        if message not in self.warnings:
            self.warnings.append(message)

    def definitions(self) -> dict[str, str]:
        """msgtype -> message definition text, where the container stores them."""
        return {}

    def close(self) -> None:  # readers with open handles override this
        return None

    def __enter__(self) -> Any:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


class ScanningRecording(RecordingBase):
    """A file read record by record: topics from its index where it has one, else by a scan."""

    _topics: list[TopicInfo] | None
    _defs: dict[str, str]

    def _topics_quick(self) -> list[TopicInfo] | None:
        """Topics from the file's index or summary; None when it has none (a cut file)."""
        raise NotImplementedError

    def _topics_by_scan(self) -> list[TopicInfo]:
        raise NotImplementedError

    def topics(self) -> list[TopicInfo]:
        if self._topics is None:
            self._topics = self._topics_quick() or self._topics_by_scan()
        return self._topics

    def definitions(self) -> dict[str, str]:
        self.topics()
        return dict(self._defs)

    def _lost_chunk(
        self, chunk_pos: int, offsets: Iterable[int], why: Exception
    ) -> Iterator[RawMessage]:
        """`fetch`'s answer for a chunk that cannot be read back: a warning, and for each
        asked-for message a RawMessage without data."""
        self.warn(
            f"{self.path}: the chunk at byte {chunk_pos}, which holds keyframe images, "
            f"is corrupt ({why}); those keyframes are left out"
        )
        for offset in offsets:
            yield RawMessage("", "", 0, None, "native", (chunk_pos, offset))


class HashingFile:
    """A binary file that computes its own SHA-256 from the bytes its reader reads in order.

    Reads that continue where the hashed part ends are hashed (in a thread, so the hash runs
    beside the parsing, or inline where every core is busy anyway); reads elsewhere (seeks to
    an index, a second pass) are not. `hexdigest()` reads and hashes whatever was not read,
    so the digest is the file's whatever the reader did: the file is read once, not twice.
    """

    def __init__(self, path: Path, threaded: bool = True) -> None:
        self._fh = path.open("rb")
        self._size = path.stat().st_size
        self._hash = hashlib.sha256()
        self._upto = 0
        self._queue: queue.Queue[bytes | None] | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._queue = queue.Queue(maxsize=16)
            self._thread = threading.Thread(target=self._drain, daemon=True)
            self._thread.start()

    def _drain(self) -> None:
        assert self._queue is not None
        while (block := self._queue.get()) is not None:
            self._hash.update(block)

    def _feed(self, data: bytes) -> None:
        if self._queue is not None:
            self._queue.put(data)
        else:
            self._hash.update(data)

    def read(self, n: int = -1) -> bytes:
        pos = self._fh.tell()
        data = self._fh.read(n)
        end = pos + len(data)
        if pos <= self._upto < end:
            self._feed(data[self._upto - pos :] if pos < self._upto else data)
            self._upto = end
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._fh.seek(offset, whence)

    def goto(self, offset: int, read_through: int = 8 << 20) -> None:
        """Move to `offset`. Where it lies a little past the hashed part, the bytes in between
        are read (and hashed) first: a file read slightly out of order is then still hashed
        in one pass, and not read again for its digest."""
        if 0 <= offset - self._upto <= read_through:
            self._fh.seek(self._upto)
            while self._upto < offset:
                if not self.read(min(offset - self._upto, 1 << 20)):
                    break
        self._fh.seek(offset)

    def tell(self) -> int:
        return self._fh.tell()

    def hexdigest(self) -> str:
        """The file's SHA-256, reading the parts not read yet."""
        pos = self._fh.tell()
        self._fh.seek(self._upto)
        while self._upto < self._size:
            if not self.read(8 << 20):
                break
        self._fh.seek(pos)
        self._stop()
        return self._hash.hexdigest()

    def _stop(self) -> None:
        if self._thread is not None and self._queue is not None:
            self._queue.put(None)
            self._thread.join()
            self._thread = None

    def close(self) -> None:
        self._stop()
        self._fh.close()


def normalize_msgtype(name: str) -> str:
    """`nav_msgs/Odometry` and `nav_msgs/msg/Odometry` both become `nav_msgs/msg/Odometry`."""
    parts = name.strip().split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name.strip()


IDL_SEPARATOR = "=" * 80
"""The line between concatenated definitions (ROS 1 `message_definition`, MCAP `ros2msg` and
`ros2idl` schemas)."""


def ros_types(text: str, msgtype: str) -> dict[str, Any]:
    """The rosbags types that a message definition defines: `msg` text (the main type first,
    then `MSG: pkg/Name` sections) or IDL (sections headed `IDL: pkg/msg/Name`, as MCAP's
    `ros2idl` schemas concatenate them). Raises rosbags' parse errors."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    body = text.lstrip()
    if not (body.startswith("module") or body.startswith(IDL_SEPARATOR + "\nIDL:")):
        return dict(get_types_from_msg(text, msgtype))
    out: dict[str, Any] = {}
    for section in text.split(IDL_SEPARATOR):
        lines = section.strip().splitlines()
        if lines and lines[0].startswith("IDL:"):
            lines = lines[1:]
        if any(line.strip() for line in lines):
            out.update(get_types_from_idl("\n".join(lines)))
    return out


def sha256_of(path: Path, block: int = 8 << 20) -> str:
    """The SHA-256 of a file, or of a folder (sorted relative paths and contents)."""
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            h.update(str(f.relative_to(path)).encode() + b"\0")
        with f.open("rb") as fh:
            while chunk := fh.read(block):
                h.update(chunk)
    return h.hexdigest()
