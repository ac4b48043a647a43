"""ROS 2 bag folders: `metadata.yaml` with sqlite3 (`.db3`) or MCAP storage.

sqlite3 bags, and compressed bags of either storage (zstd, per file or per message), are read
through `rosbags.rosbag2.Reader`. Uncompressed MCAP storage goes to our MCAP reader, as a
`.mcap` file would: it peeks at image headers without decompressing the pixels, checks chunk
CRCs and salvages damaged files (docs/ingest.md gives the measured reasons).

A bag split into several files is read in time order across them. Each file is in time order
on its own (our MCAP reader sorts, sqlite3 is read by timestamp), but `rosbags` reads the
files one after another in the order metadata.yaml lists them, and files may overlap in time
(bags merged or re-split by other tools) or be listed out of order. MCAP files are merged as
they stream; through `rosbags`, where metadata.yaml's per-file spans are not disjoint and in
order (or are not given), the messages are read in windows of MERGE_WINDOW_S, each sorted.
"""

from __future__ import annotations

import heapq
import itertools
from collections import defaultdict
from collections.abc import Collection, Hashable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import Reader as Bag2Reader
from ruamel.yaml import YAML

from ..errors import RecordingError
from ..types import RawMessage, TopicInfo
from .base import RecordingBase, normalize_msgtype
from .foxglove import EncodedMessage, SchemaCodec, codec_for_ros, ros_schema
from .mcap import McapRecording

MERGE_WINDOW_S = 1.0
"""Time span (s) of one read of a split bag whose files overlap in time, sorted as a whole."""


def _file_spans(info: dict[str, Any]) -> list[tuple[int, int]] | None:
    """[start, end] (ns) of each file as metadata.yaml lists them, or None where it does not
    give them (bags before metadata version 5)."""
    files = info.get("files")
    if not isinstance(files, list) or not files:
        return None
    spans = []
    try:
        for f in files:
            start = int(f["starting_time"]["nanoseconds_since_epoch"])
            spans.append((start, start + int(f["duration"]["nanoseconds"])))
    except (KeyError, TypeError, ValueError):
        return None
    return spans


def _in_order(spans: list[tuple[int, int]] | None, n_files: int) -> bool:
    """Whether reading the files one after another gives time order."""
    if n_files <= 1:
        return True
    if spans is None or len(spans) != n_files:
        return False
    return all(a[1] <= b[0] for a, b in itertools.pairwise(spans))


def _metadata(folder: Path) -> dict[str, Any]:
    meta_path = folder / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(meta_path.read_text())
        info = doc["rosbag2_bagfile_information"]
    except FileNotFoundError:
        raise RecordingError(f"{folder} has no metadata.yaml; it is not a ROS 2 bag") from None
    except Exception as exc:
        raise RecordingError(f"{meta_path} is not valid rosbag2 metadata: {exc}") from None
    if not isinstance(info, dict):
        raise RecordingError(f"{meta_path}: rosbag2_bagfile_information is not a mapping")
    return info


class Ros2BagRecording(RecordingBase):
    """A ROS 2 bag folder.

    Locators: (file index, mcap locator) for MCAP storage read by our reader; else
    (connection id, timestamp, k): the k-th message of that connection at that timestamp,
    which `fetch` asks the bag for by its timestamp (an indexed lookup in sqlite3)."""

    format = "rosbag2"

    def __init__(self, folder: Path) -> None:
        self.path = folder
        self.warnings: list[str] = []
        info = _metadata(folder)
        storage = str(info.get("storage_identifier", "sqlite3"))
        if storage not in ("sqlite3", "mcap"):
            raise RecordingError(f"{folder}: storage {storage!r} is not supported (sqlite3, mcap)")
        compressed = str(info.get("compression_mode") or "").lower() not in ("", "none")
        self._mcaps: list[McapRecording] = []
        self._bag: Bag2Reader | None = None
        self._conns: dict[int, Connection] = {}
        if storage == "mcap" and not compressed:
            files = [folder / Path(p).name for p in info.get("relative_file_paths", [])]
            if not files:
                files = sorted(folder.glob("*.mcap"))
            missing = [str(f) for f in files if not f.exists()]
            if missing:
                raise RecordingError(
                    f"{folder}: bag files listed in metadata.yaml are missing: {missing}"
                )
            try:
                for f in files:
                    self._mcaps.append(McapRecording(f))
            except BaseException:
                self.close()
                raise
            return
        try:
            bag = Bag2Reader(folder)
            bag.open()
        except Exception as exc:  # rosbags' ReaderError, sqlite's (apsw) errors, ...
            raise RecordingError(f"{folder}: not a readable ROS 2 bag: {exc}") from None
        self._bag = bag
        self._conns = {c.id: c for c in bag.connections}
        self._fox: dict[int, SchemaCodec] = {
            c.id: codec_for_ros(c.msgtype, c.msgdef.data or "")
            for c in bag.connections
            if ros_schema(c.msgtype) is not None
        }
        """Connections of ROS 2's foxglove_msgs, read as their Foxglove schemas."""
        n_files = len(info.get("relative_file_paths") or [None])
        self._sequential = _in_order(_file_spans(info), n_files)
        """Whether rosbags' file-after-file read is in time order."""

    def close(self) -> None:
        for m in self._mcaps:
            m.close()
        self._mcaps = []
        if self._bag is not None:
            bag, self._bag = self._bag, None
            bag.close()

    def definitions(self) -> dict[str, str]:
        if self._mcaps:
            return {k: v for m in self._mcaps for k, v in m.definitions().items()}
        return {
            normalize_msgtype(c.msgtype): c.msgdef.data
            for c in self._conns.values()
            if c.msgdef.format in (MessageDefinitionFormat.MSG, MessageDefinitionFormat.IDL)
            and c.msgdef.data
        }

    def topics(self) -> list[TopicInfo]:
        merged: dict[str, TopicInfo] = {}
        if self._mcaps:
            for m in self._mcaps:
                for t in m.topics():
                    prev = merged.get(t.name)
                    n = (t.count or 0) + (prev.count or 0 if prev else 0)
                    merged[t.name] = TopicInfo(t.name, t.msgtype, t.encoding, n)
            self.warnings = [w for m in self._mcaps for w in m.warnings]
            return list(merged.values())
        for c in self._conns.values():
            prev = merged.get(c.topic)
            n = int(c.msgcount) + (prev.count or 0 if prev else 0)
            fox = self._fox.get(c.id)
            if fox is not None:
                merged[c.topic] = TopicInfo(c.topic, fox.schema_name, "native", n)
            else:
                merged[c.topic] = TopicInfo(c.topic, normalize_msgtype(c.msgtype), "cdr", n)
        return list(merged.values())

    def _connections(self, wanted: set[str] | None) -> list[Connection]:
        return [c for c in self._conns.values() if wanted is None or c.topic in wanted]

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        wanted = None if topics is None else set(topics)
        if self._mcaps:
            yield from self._merged_mcaps(wanted, peek)
            return
        if self._bag is None:
            return
        conns = self._connections(wanted)
        if not conns:  # rosbags reads every connection when given none
            return
        types = {c.id: self._msgtype(c) for c in conns}
        last: dict[int, tuple[int, int]] = {}  # connection -> (timestamp, messages at it)
        try:
            for c, ts, data in self._bag_messages(conns):
                prev_ts, k = last.get(c.id, (-1, 0))
                k = k + 1 if prev_ts == ts else 0
                last[c.id] = (ts, k)
                yield self._raw(c, types[c.id], int(ts), data, k)
        except Exception as exc:  # a damaged database: keep what was read before it
            self.warn(f"{self.path}: read stopped by an error in the bag: {exc}")

    def _msgtype(self, c: Connection) -> str:
        fox = self._fox.get(c.id)
        return fox.schema_name if fox is not None else normalize_msgtype(c.msgtype)

    def _raw(self, c: Connection, msgtype: str, ts: int, data: bytes | None, k: int) -> RawMessage:
        """A message of connection `c`, the k-th at timestamp `ts` (its locator)."""
        fox = self._fox.get(c.id)
        if fox is not None and data is not None:
            return RawMessage(
                c.topic, msgtype, ts, EncodedMessage(data, fox), "native", (c.id, ts, k)
            )
        return RawMessage(c.topic, msgtype, ts, data, "native" if fox else "cdr", (c.id, ts, k))

    def _merged_mcaps(self, wanted: set[str] | None, peek: Collection[str]) -> Iterator[RawMessage]:
        """The MCAP files' messages merged by log time (a tie goes to the file listed first)."""

        def stream(i: int, m: McapRecording) -> Iterator[RawMessage]:
            for msg in m.messages(wanted, peek):
                yield replace(msg, locator=(i, msg.locator))

        streams = [stream(i, m) for i, m in enumerate(self._mcaps)]
        yield from heapq.merge(*streams, key=lambda msg: msg.log_time_ns)
        for m in self._mcaps:
            for w in m.warnings:
                self.warn(w)

    def _bag_messages(self, conns: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """rosbags' messages of `conns` in time order: as they come where the files follow
        one another, else window by window, each sorted by timestamp (stable: a tie keeps
        rosbags' file order, as `fetch`'s lookup by timestamp sees it)."""
        assert self._bag is not None
        if self._sequential:
            yield from self._bag.messages(conns)
            return
        step = round(MERGE_WINDOW_S * 1e9)
        start, end = int(self._bag.start_time), int(self._bag.end_time)
        for t0 in range(start, max(end, start + 1), step):
            window = list(self._bag.messages(conns, start=t0, stop=t0 + step))
            window.sort(key=lambda m: m[1])
            yield from window

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]:
        if self._mcaps:
            by_file: dict[int, list[Any]] = defaultdict(list)
            for loc in locators:
                pair = cast(tuple[int, Any], loc)
                by_file[int(pair[0])].append(pair[1])
            for fi, inner in sorted(by_file.items()):
                for msg in self._mcaps[fi].fetch(inner):
                    yield replace(msg, locator=(fi, msg.locator))
            return
        assert self._bag is not None
        by_time: dict[int, set[tuple[int, int]]] = defaultdict(set)
        for loc in locators:
            cid, ts, k = cast(tuple[int, int, int], loc)
            by_time[int(ts)].add((int(cid), int(k)))
        if by_time and not self._indexed():
            yield from self._fetch_in_one_pass(by_time)
            return
        for ts, keys in sorted(by_time.items()):
            conns = [self._conns[cid] for cid in sorted({cid for cid, _ in keys})]
            seen: dict[int, int] = defaultdict(int)
            try:
                for c, t, data in self._bag.messages(conns, start=ts, stop=ts + 1):
                    key = (c.id, seen[c.id])
                    seen[c.id] += 1
                    if key in keys:
                        keys.discard(key)
                        yield self._raw(c, self._msgtype(c), int(t), data, key[1])
            except Exception as exc:
                self.warn(f"{self.path}: a message could not be read back: {exc}")
            for cid, k in sorted(keys):  # not found again: reported as unreadable
                c = self._conns[cid]
                yield self._raw(c, self._msgtype(c), ts, None, k)

    def _indexed(self) -> bool:
        """Whether every sqlite3 file has an index on the message timestamps (rosbag2 since
        Humble, rosbags): then a lookup by timestamp is cheap, else it scans the table."""
        storages = getattr(getattr(self._bag, "storage", None), "storages", None)
        if not storages:
            return True
        for st in storages:
            db = getattr(st, "dbconn", None)
            if db is None:  # not sqlite3 (compressed MCAP storage): its reader seeks
                continue
            try:
                rows = list(
                    db.execute(
                        "SELECT sql FROM sqlite_master WHERE type = 'index' AND "
                        "tbl_name = 'messages'"
                    )
                )
            except Exception:
                return False
            if not any("timestamp" in str(r[0]).lower() for r in rows):
                return False
        return True

    def _fetch_in_one_pass(self, by_time: dict[int, set[tuple[int, int]]]) -> Iterator[RawMessage]:
        """The asked-for messages from one read over their topics' time span."""
        assert self._bag is not None
        cids = sorted({cid for keys in by_time.values() for cid, _ in keys})
        conns = [self._conns[cid] for cid in cids]
        last: dict[int, tuple[int, int]] = {}
        try:
            for c, ts, data in self._bag.messages(conns, start=min(by_time), stop=max(by_time) + 1):
                prev_ts, k = last.get(c.id, (-1, 0))
                k = k + 1 if prev_ts == ts else 0
                last[c.id] = (ts, k)
                keys = by_time.get(int(ts))
                if keys is not None and (c.id, k) in keys:
                    keys.discard((c.id, k))
                    yield self._raw(c, self._msgtype(c), int(ts), data, k)
        except Exception as exc:
            self.warn(f"{self.path}: messages could not be read back: {exc}")
        for ts, keys in sorted(by_time.items()):
            for cid, k in sorted(keys):
                c = self._conns[cid]
                yield self._raw(c, self._msgtype(c), ts, None, k)
