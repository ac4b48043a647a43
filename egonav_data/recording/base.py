"""What every recording reader offers, whatever the container."""

from __future__ import annotations

import hashlib
import queue
import threading
from collections.abc import Collection, Hashable, Iterable, Iterator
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
        """Messages of `topics` (all if None) in file order. For topics in `peek` a reader may
        give only the first few KiB of each payload (enough for headers): big images are
        then not decompressed on this pass."""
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
