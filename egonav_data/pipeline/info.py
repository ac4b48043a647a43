"""A look inside a recording or a dataset, writing nothing: what `egonav-info` prints.

For a recording: its topics with their types, message counts and rates (from one pass over
the messages' log times, image payloads past their header left unread), and the roles ingest
would give them: a dry run of the same role selection ingest runs (`dry_run_roles`). For a
dataset: each done recording's split, duration, distance walked, median speed, keyframes,
panoramas and their fill, and the settings it was built with (its marker). The JSON form of
both is documented in docs/info.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..config import IngestConfig
from ..errors import DatasetError, EgonavDataError, InputError, RoleError
from ..recording import SUPPORTED, Recording, detect_format, discover_sources, open_recording
from ..recording.roles import Roles, config_for, recording_roles, require_roles
from ..stages.panorama import EMPTY_DEPTH, PIXELS
from ..store import INFO_PATH
from ..store.reads import DatasetReader
from ..types import TopicInfo

INFO_SCHEMA_VERSION = 1
"""The version of the JSON documents `as_dict` returns (docs/info.md)."""

EXPECTED = (
    f"a recording, a folder of recordings or an EgoNav dataset (a folder with {INFO_PATH}); "
    f"recordings: {SUPPORTED}"
)


# --------------------------------------------------------------------------- recordings
@dataclass(frozen=True)
class TopicStats:
    """One topic as the pass over the recording saw it.

    count: messages (the container's index count where the pass was skipped or could not
    read the topic's encoding; None where neither knows); first_ns, last_ns: log times of the
    first and last message, ns (None without a pass); roles: what ingest would read it as.
    """

    name: str
    msgtype: str
    count: int | None
    first_ns: int | None = None
    last_ns: int | None = None
    roles: tuple[str, ...] = ()

    @property
    def rate_hz(self) -> float | None:
        """Messages a second between the first and the last one; None below two messages."""
        if self.count is None or self.count < 2 or self.first_ns is None or self.last_ns is None:
            return None
        span_s = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span_s if span_s > 0 else None

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "msgtype": self.msgtype,
            "count": self.count,
            "rate_hz": _round(self.rate_hz, 4),
            "first_ns": self.first_ns,
            "last_ns": self.last_ns,
            "roles": list(self.roles),
        }


@dataclass(frozen=True)
class RecordingInfo:
    """What `recording_info` found. `roles` are those ingest would choose (None where the
    choice itself failed); `roles_error` says why ingest would refuse the recording."""

    path: str
    format: str
    size_bytes: int
    topics: tuple[TopicStats, ...]
    scanned: bool
    roles: Roles | None
    roles_error: str | None
    pose_only: bool
    """Whether the dry run ingested the trajectory alone (asked, or a format without images)."""
    static_pose: bool
    warnings: tuple[str, ...] = ()

    @property
    def messages(self) -> int:
        return sum(t.count or 0 for t in self.topics)

    @property
    def start_ns(self) -> int | None:
        firsts = [t.first_ns for t in self.topics if t.first_ns is not None]
        return min(firsts) if firsts else None

    @property
    def end_ns(self) -> int | None:
        lasts = [t.last_ns for t in self.topics if t.last_ns is not None]
        return max(lasts) if lasts else None

    @property
    def duration_s(self) -> float | None:
        """From the first to the last message's log time (None without a pass)."""
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9

    def as_dict(self) -> dict[str, Any]:
        roles = None
        if self.roles is not None:
            roles = {
                f.name: list(v) if isinstance(v := getattr(self.roles, f.name), tuple) else v
                for f in dataclasses.fields(self.roles)
            }
        return {
            "kind": "recording",
            "schema_version": INFO_SCHEMA_VERSION,
            "path": self.path,
            "format": self.format,
            "size_bytes": self.size_bytes,
            "scanned": self.scanned,
            "messages": self.messages,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": _round(self.duration_s, 6),
            "topics": [t.as_dict() for t in self.topics],
            "roles": roles,
            "roles_error": self.roles_error,
            "pose_only": self.pose_only,
            "static_pose": self.static_pose,
            "warnings": list(self.warnings),
        }

    def summary(self) -> str:
        """A few readable lines and a table of the topics."""
        size = f"{self.size_bytes:,} bytes"
        lines = [f"recording {self.path} ({self.format}, {size})"]
        if self.scanned:
            span = f"{self.duration_s:.3f} s" if self.duration_s is not None else "no time"
            lines.append(
                f"{self.messages} messages on {len(self.topics)} topic(s) over {span} (log time)"
            )
        else:
            lines.append(f"{len(self.topics)} topics; counts from the index, no pass (--quick)")
        lines.append("")
        lines.extend(_topic_table(self.topics))
        lines.append("")
        lines.extend(self._roles_lines())
        lines.extend(f"warning: {w}" for w in self.warnings)
        return "\n".join(lines)

    def _roles_lines(self) -> list[str]:
        mode = " (pose only)" if self.pose_only else " (static pose)" if self.static_pose else ""
        out = []
        if self.roles is not None:
            picked = [
                f"{role} {_short_list(topics)}" for role, topics in _role_topics(self.roles).items()
            ]
            out.append(f"ingest would read{mode}: {'; '.join(picked) or 'nothing'}")
        if self.roles_error is not None:
            out.append(f"ingest would refuse it: {self.roles_error}")
        return out


def dry_run_roles(
    rec: Recording, config: IngestConfig | None = None
) -> tuple[Roles | None, str | None, IngestConfig]:
    """The roles ingest would choose for `rec` with `config`, as ingest chooses them: the
    same `resolve_roles` and `require_roles`, with pose_only set for formats without images.

    Returns (roles, why ingest would refuse the recording or None, the config used). Roles
    are None only where the choice itself failed (an ambiguous or missing mapped topic)."""
    cfg = config_for(rec, config or IngestConfig())
    try:
        roles = recording_roles(rec, cfg)
    except RoleError as exc:
        return None, str(exc), cfg
    try:
        require_roles(roles, cfg, rec.topics(), str(rec.path))
    except RoleError as exc:
        return roles, str(exc), cfg
    return roles, None, cfg


def recording_info(
    path: str | Path, config: IngestConfig | None = None, *, scan: bool = True
) -> RecordingInfo:
    """Topics, counts, rates and the roles ingest would choose for one recording.

    `scan`: one pass over every message for the counts and log times (image payloads past
    their header are not read where the container allows it); without it, counts come from
    the container's index and there are no rates. Raises RecordingError for a recording that
    cannot be opened; a role that cannot be chosen is reported in `roles_error`, not raised."""
    p = Path(path)
    with open_recording(p, threaded_hash=False) as rec:
        topics = rec.topics()
        roles, error, cfg = dry_run_roles(rec, config)
        times = _message_times(rec, topics) if scan else {}
        by_role = _roles_by_topic(roles) if roles is not None else {}
        stats = []
        for t in topics:
            seen = times.get(t.name)
            count, first, last = seen if seen is not None else (t.count, None, None)
            stats.append(TopicStats(t.name, t.msgtype, count, first, last, by_role.get(t.name, ())))
        return RecordingInfo(
            path=str(p),
            format=rec.format,
            size_bytes=_size(p),
            topics=tuple(stats),
            scanned=scan,
            roles=roles,
            roles_error=error,
            pose_only=cfg.pose_only,
            static_pose=cfg.static_pose,
            warnings=tuple(rec.warnings),
        )


def _message_times(
    rec: Recording, topics: list[TopicInfo]
) -> dict[str, tuple[int, int | None, int | None]]:
    """Topic -> (messages, first log time, last log time) from one pass."""
    count: dict[str, int] = {}
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    names = [t.name for t in topics]
    for msg in rec.messages(None, peek=names):
        name, t = msg.topic, msg.log_time_ns
        if name in count:
            count[name] += 1
            first[name] = min(first[name], t)
            last[name] = max(last[name], t)
        else:
            count[name], first[name], last[name] = 1, t, t
    return {n: (count[n], first[n], last[n]) for n in count}


def _roles_by_topic(roles: Roles) -> dict[str, tuple[str, ...]]:
    out: dict[str, list[str]] = {}
    for role, topics in _role_topics(roles).items():
        for t in topics:
            out.setdefault(t, []).append(role)
    return {t: tuple(r) for t, r in out.items()}


def _role_topics(roles: Roles) -> dict[str, list[str]]:
    """Role name -> its topics, in the order the contract lists the roles."""
    out: dict[str, list[str]] = {}
    if roles.pose_tracks:
        out["pose (tf)" if roles.pose_from_tf else "pose"] = list(roles.pose_tracks)
    for role in (
        "color",
        "depth",
        "color_info",
        "depth_info",
        "semantic",
        "joints",
        "tf",
        "tf_static",
        "depth_units",
    ):
        topic = getattr(roles, role)
        if topic:
            out.setdefault(role, []).append(topic)
    if roles.stream_tf:
        out["extrinsic"] = list(roles.stream_tf.values())
    return out


def _topic_table(topics: Iterable[TopicStats], limit: int = 50) -> list[str]:
    """Topics that play a role first, then by name; at most `limit` rows in all."""
    ordered = sorted(topics, key=lambda t: (not t.roles, t.name))
    rows = [
        [
            t.name,
            t.msgtype,
            "?" if t.count is None else str(t.count),
            "-" if t.rate_hz is None else f"{t.rate_hz:.2f}",
            ", ".join(t.roles),
        ]
        for t in ordered[:limit]
    ]
    lines = _table(["topic", "type", "count", "rate_hz", "role"], rows, right={2, 3})
    if len(ordered) > limit:
        lines.append(f"... and {len(ordered) - limit} more topics (--json lists every one)")
    return lines


# --------------------------------------------------------------------------- datasets
VmStatus = Literal["none", "ok", "invalid"]


@dataclass(frozen=True)
class DatasetRecordingInfo:
    """One done recording of a dataset.

    duration_s: first to last frame; distance_m: the path length within segments (never
    across a gap or from one track to the next); median_speed_mps: the median of the
    frame-to-frame speeds within segments (None below two frames); fill_share: the share of
    panorama pixels with depth (0..1, None without panoramas), from the build's record
    (`fill_from` = "marker") or counted from the panoramas (`fill_from` = "panoramas")."""

    recording_id: str
    split: str | None
    source: str | None
    source_format: str | None
    frames: int
    segments: int
    tracks: int
    duration_s: float
    distance_m: float
    median_speed_mps: float | None
    keyframes: int
    panoramas: int
    fill_share: float | None
    fill_from: str | None
    vm_status: VmStatus
    vm_problem: str | None
    config_hash: str | None
    ingest_config: dict[str, Any] = field(default_factory=dict)
    vm_config: dict[str, Any] | None = None
    warnings: tuple[str, ...] = ()
    """What ingest noted about the recording (its marker's warnings)."""

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["warnings"] = list(self.warnings)
        for key, digits in (("duration_s", 6), ("distance_m", 4), ("median_speed_mps", 4)):
            d[key] = _round(d[key], digits)
        return d


@dataclass(frozen=True)
class DatasetInfo:
    """What `dataset_info` found: the dataset's own settings (meta/info.json), its done
    recordings, the ids of those not done, and a line for each recording it could not read."""

    path: str
    format_version: int
    fps: float
    tool_version: str | None
    config: dict[str, Any]
    vm_built_with: dict[str, Any] | None
    recordings: tuple[DatasetRecordingInfo, ...]
    not_done: tuple[str, ...] = ()
    problems: tuple[str, ...] = ()

    def totals(self) -> dict[str, Any]:
        recs = self.recordings
        splits: dict[str, int] = {}
        for r in recs:
            splits[r.split or "none"] = splits.get(r.split or "none", 0) + 1
        return {
            "recordings": len(recs),
            "splits": splits,
            "frames": sum(r.frames for r in recs),
            "duration_s": round(sum(r.duration_s for r in recs), 6),
            "distance_m": round(sum(r.distance_m for r in recs), 4),
            "keyframes": sum(r.keyframes for r in recs),
            "panoramas": sum(r.panoramas for r in recs),
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": "dataset",
            "schema_version": INFO_SCHEMA_VERSION,
            "path": self.path,
            "format_version": self.format_version,
            "fps": self.fps,
            "tool_version": self.tool_version,
            "config": self.config,
            "vm_built_with": self.vm_built_with,
            "totals": self.totals(),
            "recordings": [r.as_dict() for r in self.recordings],
            "not_done": list(self.not_done),
            "problems": list(self.problems),
        }

    def summary(self) -> str:
        t = self.totals()
        splits = ", ".join(
            f"{n} {'without a split' if s == 'none' else s}" for s, n in sorted(t["splits"].items())
        )
        lines = [
            f"dataset {self.path}: format {self.format_version}, {self.fps:g} Hz frames, "
            f"made by egonav {self.tool_version or '?'}",
            f"{t['recordings']} recordings ({splits or 'none'}): {t['duration_s']:.1f} s, "
            f"{t['distance_m']:.1f} m walked, {t['keyframes']} keyframes, "
            f"{t['panoramas']} panoramas",
            "",
        ]
        rows = [
            [
                r.recording_id,
                r.split or "-",
                f"{r.duration_s:.2f}",
                f"{r.distance_m:.2f}",
                "-" if r.median_speed_mps is None else f"{r.median_speed_mps:.2f}",
                str(r.frames),
                str(r.segments),
                str(r.keyframes),
                str(r.panoramas),
                "-" if r.fill_share is None else f"{100 * r.fill_share:.1f}%",
            ]
            for r in self.recordings
        ]
        headers = ["recording", "split", "duration_s", "distance_m", "median_mps", "frames"]
        headers += ["segments", "keyframes", "panoramas", "fill"]
        lines.extend(_table(headers, rows, right=set(range(2, 10))))
        lines.extend(["", "settings:", *self._settings_lines()])
        noted = [(r.recording_id, w) for r in self.recordings for w in r.warnings]
        if noted:
            lines.extend(["", "ingest warnings:", *(f"  {rid}: {w}" for rid, w in noted)])
        invalid = [r for r in self.recordings if r.vm_status == "invalid"]
        if self.not_done or self.problems or invalid:
            lines.extend(["", "problems:"])
            lines.extend(f"  {r.recording_id}: panoramas unusable: {r.vm_problem}" for r in invalid)
            lines.extend(f"  {rid}: ingest not done" for rid in self.not_done)
            lines.extend(f"  {p}" for p in self.problems)
        return "\n".join(lines)

    def _settings_lines(self) -> list[str]:
        from .build_vm import VmConfig

        ingest_default = IngestConfig().to_dict()
        vm_default = dataclasses.asdict(VmConfig())
        groups: dict[str, list[str]] = {}
        for r in self.recordings:
            changed = _changed(r.ingest_config, ingest_default)
            key = f"  ingest config {r.config_hash or '?'}: {_describe_changes(changed)}"
            groups.setdefault(key, []).append(r.recording_id)
        for r in self.recordings:
            if r.vm_config is None:
                key = "  no visual memory"
            else:
                changed = _changed(r.vm_config, vm_default)
                changed["segmenter"] = r.vm_config.get("segmenter", "?")
                key = f"  visual memory: {_describe_changes(changed)}"
            groups.setdefault(key, []).append(r.recording_id)
        return [f"{k}: {_short_list(ids, 8)}" for k, ids in groups.items()]


def dataset_info(path: str | Path) -> DatasetInfo:
    """Every done recording of a dataset, measured from its frames, keyframes and panoramas
    and described by its marker. Raises DatasetError where `path` is not a dataset (or of
    another format version); a recording that cannot be read is a line in `problems`."""
    reader = DatasetReader(path)
    ds = reader.dataset
    markers = ds.markers()
    recs, problems = [], []
    for rid in reader.recordings():
        try:
            recs.append(_recording_of_dataset(reader, rid))
        except (DatasetError, KeyError, OSError, pa.ArrowException) as exc:
            problems.append(f"{rid}: {_message(exc)}")
    info = ds.info
    vm = info.get("vm") if isinstance(info.get("vm"), dict) else {}
    return DatasetInfo(
        path=str(path),
        format_version=int(info["format_version"]),
        fps=float(info.get("fps", 0.0)),
        tool_version=info.get("tool_version"),
        config=dict(info.get("config") or {}),
        vm_built_with=vm.get("built_with") if vm else None,
        recordings=tuple(recs),
        not_done=tuple(sorted(k for k, m in markers.items() if m.get("status") != "done")),
        problems=tuple(problems),
    )


def _recording_of_dataset(reader: DatasetReader, rid: str) -> DatasetRecordingInfo:
    marker = reader.marker(rid)
    f = reader.frames(rid)
    t = f["t_ns"].astype(np.int64)
    distance, speed = walked(f["position_m"], t, f["segment_id"])
    keyframes = len(reader.keyframes(rid)["frame_index"])
    vm_marker = marker.get("vm") if isinstance(marker.get("vm"), dict) else None
    status, problem, panoramas = _vm_state(reader, rid, vm_marker)
    fill, fill_from = None, None
    if panoramas:
        if vm_marker is not None and vm_marker.get("filled_fraction") is not None:
            fill, fill_from = float(vm_marker["filled_fraction"]), "marker"
        elif status == "ok":
            fill, fill_from = fill_share(reader, rid), "panoramas"
    return DatasetRecordingInfo(
        recording_id=rid,
        split=reader.split(rid),
        source=marker.get("source"),
        source_format=marker.get("source_format"),
        frames=len(t),
        segments=len(np.unique(f["segment_id"])),
        tracks=len(np.unique(f["track_id"])) if "track_id" in f else 1,
        duration_s=float(t.max() - t.min()) / 1e9 if len(t) else 0.0,
        distance_m=distance,
        median_speed_mps=speed,
        keyframes=keyframes,
        panoramas=panoramas,
        fill_share=fill,
        fill_from=fill_from,
        vm_status=status,
        vm_problem=problem,
        config_hash=marker.get("config_hash"),
        ingest_config=dict(marker.get("config") or {}),
        vm_config=dict(vm_marker["config"]) if vm_marker and "config" in vm_marker else None,
        warnings=tuple(str(w) for w in marker.get("warnings") or ()),
    )


def walked(
    position_m: np.ndarray, t_ns: np.ndarray, segment_id: np.ndarray
) -> tuple[float, float | None]:
    """(path length in m, median speed in m/s) of frames (N, 3) m at t_ns (N,) ns, counting
    only steps between consecutive frames of one segment."""
    if len(t_ns) < 2:
        return 0.0, None
    within = segment_id[1:] == segment_id[:-1]
    step_m = np.linalg.norm(np.diff(position_m, axis=0), axis=1)[within]
    dt_s = np.diff(t_ns.astype(np.int64))[within] / 1e9
    if not len(step_m):
        return 0.0, None
    ok = dt_s > 0
    speed = float(np.median(step_m[ok] / dt_s[ok])) if ok.any() else None
    return float(step_m.sum()), speed


def _vm_state(
    reader: DatasetReader, rid: str, vm_marker: Mapping[str, Any] | None
) -> tuple[VmStatus, str | None, int]:
    """(status, why it is unusable, panorama rows on disk)."""
    path = reader.dataset.table_path("vm", rid)
    if not path.exists() and vm_marker is None:
        return "none", None, 0
    try:
        rows = int(pq.ParquetFile(path).metadata.num_rows) if path.exists() else 0
    except (OSError, pa.ArrowException) as exc:
        return "invalid", f"{path} is unreadable ({exc}); rebuild it with egonav-build-vm", 0
    try:
        reader.panoramas(rid, [])  # the reader's own checks against the frames
    except (DatasetError, OSError, pa.ArrowException) as exc:
        return "invalid", str(exc), rows
    return "ok", None, rows


def fill_share(reader: DatasetReader, recording_id: str) -> float:
    """The share of a recording's panorama pixels that have depth, counted from every
    panorama (a read of the whole vm partition)."""
    filled = total = 0
    for _rid, _fi, panos in reader.iter_panoramas([recording_id]):
        filled += int(np.count_nonzero(panos[:, 3] != EMPTY_DEPTH))
        total += len(panos) * PIXELS
    return filled / total if total else 0.0


# --------------------------------------------------------------------------- any path
def describe(
    path: str | Path, config: IngestConfig | None = None, *, scan: bool = True
) -> RecordingInfo | DatasetInfo | FolderInfo:
    """A dataset, a recording, or a folder of recordings, described.

    Raises InputError for a path that is none of them, DatasetError for a dataset of another
    format version, RecordingError for a recording that cannot be opened."""
    p = Path(path)
    kind = input_kind(p)
    if kind == "dataset":
        return dataset_info(p)
    if kind == "recording":
        return recording_info(p, config, scan=scan)
    found, _ = discover_sources([p])
    infos, problems = [], []
    for rec in found:
        try:
            infos.append(recording_info(rec, config, scan=scan))
        except (EgonavDataError, OSError) as exc:
            problems.append(f"{rec}: {_message(exc)}")
    return FolderInfo(str(p), tuple(infos), tuple(problems))


def input_kind(path: Path) -> Literal["dataset", "recording", "folder"]:
    """What `path` is; InputError naming it and what was expected when it is none of them."""
    if not path.exists():
        raise InputError(f"{str(path)!r} does not exist; expected {EXPECTED.split(';')[0]}")
    if path.is_dir() and (path / INFO_PATH).exists():
        return "dataset"
    if detect_format(path) is not None:
        return "recording"
    if path.is_dir() and discover_sources([path])[0]:
        return "folder"
    what = "folder" if path.is_dir() else "file"
    raise InputError(
        f"{str(path)!r} is a {what} that is neither a recording nor a dataset; expected {EXPECTED}"
    )


@dataclass(frozen=True)
class FolderInfo:
    """The recordings found in a folder (as ingest would find them), and a line for each one
    that could not be opened."""

    path: str
    recordings: tuple[RecordingInfo, ...]
    problems: tuple[str, ...] = ()

    def as_dict(self) -> dict[str, Any]:
        return {
            "kind": "recordings",
            "schema_version": INFO_SCHEMA_VERSION,
            "path": self.path,
            "recordings": [r.as_dict() for r in self.recordings],
            "problems": list(self.problems),
        }

    def summary(self) -> str:
        parts = [
            f"folder {self.path}: {len(self.recordings)} recordings"
            + (f", {len(self.problems)} unreadable" if self.problems else "")
        ]
        parts.extend(f"\n{r.summary()}" for r in self.recordings)
        parts.extend(f"unreadable: {p}" for p in self.problems)
        return "\n".join(parts)


# --------------------------------------------------------------------------- helpers
def _size(p: Path) -> int:
    if p.is_file():
        return p.stat().st_size
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())


def _round(value: float | None, digits: int) -> float | None:
    return None if value is None else round(float(value), digits)


def _message(exc: BaseException) -> str:
    text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
    return text if isinstance(exc, EgonavDataError | KeyError) else f"{type(exc).__name__}: {text}"


def _short_list(items: list[str], limit: int = 4) -> str:
    if len(items) <= limit:
        return ", ".join(items)
    return f"{len(items)} ({', '.join(items[:limit])}, ...)"


def _changed(settings: Mapping[str, Any], defaults: Mapping[str, Any]) -> dict[str, Any]:
    """The settings that are not the defaults (keys the defaults lack included)."""
    return {k: v for k, v in sorted(settings.items()) if k not in defaults or defaults[k] != v}


def _describe_changes(changed: Mapping[str, Any]) -> str:
    if not changed:
        return "defaults"
    return ", ".join(f"{k}={v}" for k, v in changed.items()) + "; defaults otherwise"


def _table(headers: list[str], rows: list[list[str]], right: set[int]) -> list[str]:
    widths = [max([len(h), *(len(r[i]) for r in rows)]) for i, h in enumerate(headers)]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    return [line(headers), *(line(r) for r in rows)]


__all__ = [
    "EXPECTED",
    "INFO_SCHEMA_VERSION",
    "DatasetInfo",
    "DatasetRecordingInfo",
    "FolderInfo",
    "InputError",
    "RecordingInfo",
    "TopicStats",
    "dataset_info",
    "describe",
    "dry_run_roles",
    "fill_share",
    "input_kind",
    "recording_info",
    "walked",
]
