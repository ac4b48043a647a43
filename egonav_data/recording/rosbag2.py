"""ROS 2 bag folders: `metadata.yaml` with sqlite3 (`.db3`) or MCAP storage."""

from __future__ import annotations

import sqlite3
from collections.abc import Collection, Hashable, Iterable, Iterator
from dataclasses import replace
from pathlib import Path
from typing import Any, cast

from ruamel.yaml import YAML

from ..errors import RecordingError
from ..types import MessageEncoding, RawMessage, TopicInfo
from .base import RecordingBase, normalize_msgtype
from .mcap import McapRecording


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
    """A ROS 2 bag folder. Locators are (file index, row id) or (file index, mcap locator)."""

    format = "rosbag2"

    def __init__(self, folder: Path) -> None:
        self.path = folder
        self.warnings: list[str] = []
        info = _metadata(folder)
        self._storage = str(info.get("storage_identifier", "sqlite3"))
        if info.get("compression_mode"):
            raise RecordingError(
                f"{folder}: compressed ROS 2 bags (compression_mode="
                f"{info['compression_mode']!r}) are not supported; run `ros2 bag decompress` "
                "first or record with MCAP chunk compression instead"
            )
        files = [folder / p for p in info.get("relative_file_paths", [])]
        if not files:
            files = sorted(folder.glob("*.db3" if self._storage == "sqlite3" else "*.mcap"))
        missing = [str(f) for f in files if not f.exists()]
        if missing:
            raise RecordingError(
                f"{folder}: bag files listed in metadata.yaml are missing: {missing}"
            )
        if self._storage not in ("sqlite3", "mcap"):
            raise RecordingError(
                f"{folder}: storage {self._storage!r} is not supported (sqlite3, mcap)"
            )
        self._files = files
        self._mcaps: list[McapRecording] = []
        self._dbs: list[sqlite3.Connection] = []
        try:
            if self._storage == "mcap":
                for f in files:
                    self._mcaps.append(McapRecording(f))
            else:
                for f in files:
                    db = sqlite3.connect(f"file:{f}?mode=ro", uri=True)
                    self._dbs.append(db)
                    try:
                        db.execute("SELECT count(*) FROM topics").fetchone()
                    except sqlite3.DatabaseError as exc:
                        raise RecordingError(
                            f"{f} is not a readable rosbag2 sqlite3 file: {exc}"
                        ) from None
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        for m in self._mcaps:
            m.close()
        for db in self._dbs:
            db.close()

    def definitions(self) -> dict[str, str]:
        return {k: v for m in self._mcaps for k, v in m.definitions().items()}

    def _db_topics(self, db: sqlite3.Connection) -> dict[int, tuple[str, str, str]]:
        rows = db.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
        return {int(i): (str(n), normalize_msgtype(str(t)), str(s)) for i, n, t, s in rows}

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
        for db in self._dbs:
            counts = dict(db.execute("SELECT topic_id, count(*) FROM messages GROUP BY topic_id"))
            for tid, (name, msgtype, ser) in self._db_topics(db).items():
                prev = merged.get(name)
                n = int(counts.get(tid, 0)) + (prev.count or 0 if prev else 0)
                enc: MessageEncoding = "cdr" if ser == "cdr" else "native"
                merged[name] = TopicInfo(name, msgtype, enc, n)
        return list(merged.values())

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        wanted = None if topics is None else set(topics)
        for i, m in enumerate(self._mcaps):
            for msg in m.messages(wanted, peek):
                yield replace(msg, locator=(i, msg.locator))
            for w in m.warnings:
                self.warn(w)
        for i, db in enumerate(self._dbs):
            tmap = self._db_topics(db)
            ids = [
                t
                for t, (name, _, ser) in tmap.items()
                if ser == "cdr" and (wanted is None or name in wanted)
            ]
            if not ids:
                continue
            q = (
                f"SELECT id, topic_id, timestamp, data FROM messages WHERE topic_id IN "
                f"({','.join('?' * len(ids))}) ORDER BY timestamp, id"
            )
            try:
                for rid, tid, ts, data in db.execute(q, ids):
                    name, msgtype, _ = tmap[tid]
                    yield RawMessage(name, msgtype, int(ts), data, "cdr", (i, int(rid)))
            except sqlite3.DatabaseError as exc:
                self.warn(f"{self._files[i]}: read stopped by a database error: {exc}")

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]:
        by_file: dict[int, list[Any]] = {}
        for loc in locators:
            pair = cast(tuple[int, Any], loc)
            by_file.setdefault(int(pair[0]), []).append(pair[1])
        for fi, inner_locs in sorted(by_file.items()):
            if self._mcaps:
                for msg in self._mcaps[fi].fetch(inner_locs):
                    yield replace(msg, locator=(fi, msg.locator))
                continue
            db = self._dbs[fi]
            tmap = self._db_topics(db)
            ids = sorted(int(r) for r in inner_locs)
            for start in range(0, len(ids), 500):
                part = ids[start : start + 500]
                q = (
                    f"SELECT id, topic_id, timestamp, data FROM messages WHERE id IN "
                    f"({','.join('?' * len(part))}) ORDER BY id"
                )
                for rid, tid, ts, data in db.execute(q, part):
                    name, msgtype, _ = tmap[tid]
                    yield RawMessage(name, msgtype, int(ts), data, "cdr", (fi, int(rid)))
