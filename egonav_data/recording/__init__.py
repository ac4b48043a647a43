"""Recording readers behind one factory, `open_recording(path)`.

Adding a format is one reader module plus one entry in `_DETECTORS`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

from ..errors import RecordingError
from .base import Recording, RecordingExtras, normalize_msgtype, sha256_of
from .folders import (
    EthUcyRecording,
    SevenScenesRecording,
    TumFolderRecording,
    TumTrajectoryRecording,
    sniff_text,
)
from .mcap import MAGIC as MCAP_MAGIC
from .mcap import McapRecording
from .rosbag1 import MAGIC as BAG_MAGIC
from .rosbag1 import Ros1BagRecording
from .rosbag2 import Ros2BagRecording

__all__ = [
    "SUPPORTED",
    "EthUcyRecording",
    "McapRecording",
    "Recording",
    "RecordingExtras",
    "Ros1BagRecording",
    "Ros2BagRecording",
    "SevenScenesRecording",
    "TumFolderRecording",
    "TumTrajectoryRecording",
    "detect_format",
    "discover_sources",
    "normalize_msgtype",
    "open_recording",
    "sha256_of",
]

SUPPORTED = (
    "MCAP files (.mcap: ROS 2 CDR or ROS 1 messages); "
    "ROS 1 bags (.bag, format 2.0, rs-record bags included); "
    "ROS 2 bag folders (metadata.yaml with .db3 or .mcap); "
    "TUM RGB-D folders (rgb.txt, depth.txt, groundtruth.txt); "
    "7-Scenes folders (frame-NNNNNN.pose.txt, .color.png/.jpg, .depth.png); "
    "TUM trajectory files (timestamp tx ty tz qx qy qz qw); "
    "ETH/UCY track files (frame ped_id x y)"
)

Opener = Callable[[Path], Recording]


def _detect_file(path: Path) -> Opener | None:
    with path.open("rb") as fh:
        head = fh.read(16)
    if head.startswith(MCAP_MAGIC):
        return McapRecording
    if head.startswith(BAG_MAGIC):
        return Ros1BagRecording
    if path.suffix.lower() in (".txt", ".csv", ".tsv"):
        return sniff_text(path)
    return None


def _detect_folder(path: Path) -> Opener | None:
    if (path / "metadata.yaml").exists():
        return Ros2BagRecording
    if next(path.glob("frame-*.pose.txt"), None) is not None:
        return SevenScenesRecording
    if (path / "groundtruth.txt").exists() and (
        (path / "rgb.txt").exists() or (path / "depth.txt").exists()
    ):
        return TumFolderRecording
    return None


def detect_format(path: Path) -> Opener | None:
    """The reader for `path`, or None if it is no recording we know."""
    if path.is_dir():
        return _detect_folder(path)
    if path.is_file():
        return _detect_file(path)
    return None


def open_recording(path: str | Path, *, threaded_hash: bool = True) -> Recording:
    """Open any supported recording; use it as a context manager.

    Raises RecordingError naming the path and the supported formats when it is not one.
    `threaded_hash`: where the reader hashes the file as it reads it (MCAP, ROS 1 bags), do
    it on a thread of its own.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"recording {str(p)!r} does not exist")
    opener = detect_format(p)
    if opener is None:
        kind = "folder" if p.is_dir() else "file"
        raise RecordingError(
            f"{str(p)!r} is a {kind} of no supported recording format. Supported: {SUPPORTED}"
        )
    if opener in (McapRecording, Ros1BagRecording):
        return (
            McapRecording(p, threaded_hash)
            if opener is McapRecording
            else Ros1BagRecording(p, threaded_hash)
        )
    return opener(p)


def discover_sources(
    paths: str | Path | Iterable[str | Path],
) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Recordings under the given paths: each path is a recording, or a folder searched for them.

    Returns (recordings sorted by path, [(path, reason)] for what cannot be read: given paths
    that are no recording, and files met in a folder's search that are named like one (`.bag`,
    `.mcap`, `.db3`) but cannot be read as one, each with why and what to do).
    """
    found: list[Path] = []
    bad: list[tuple[Path, str]] = []
    if isinstance(paths, str | Path):  # one path, not its characters
        paths = [paths]
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            bad.append((p, f"recording {str(p)!r} does not exist"))
        elif detect_format(p) is not None:
            found.append(p)
        elif p.is_dir():
            unreadable: list[tuple[Path, str]] = []
            inside = _search(p, unreadable)
            found.extend(inside)
            bad.extend(unreadable)
            if not inside and not unreadable:
                bad.append(
                    (p, f"folder {str(p)!r} holds no supported recording. Supported: {SUPPORTED}")
                )
        else:
            bad.append(
                (
                    p,
                    f"{str(p)!r} is a file of no supported recording format. "
                    f"Supported: {SUPPORTED}",
                )
            )
    unique = sorted({f.resolve(): f for f in found}.values(), key=lambda f: str(f))
    return unique, bad


def _search(folder: Path, unreadable: list[tuple[Path, str]]) -> list[Path]:
    """The recordings under `folder`; files named like a recording that are none go to
    `unreadable` with the reason."""
    out: list[Path] = []
    try:
        children = sorted(folder.iterdir())
    except OSError as exc:
        unreadable.append((folder, f"folder {str(folder)!r} cannot be listed: {exc}"))
        return out
    for child in children:
        if child.name.startswith("."):
            continue
        try:
            if detect_format(child) is not None:
                out.append(child)
            elif child.is_dir():
                out.extend(_search(child, unreadable))
            elif (why := _not_a_recording(child)) is not None:
                unreadable.append((child, why))
        except OSError as exc:
            unreadable.append((child, f"{str(child)!r} cannot be read: {exc}"))
    return out


def _not_a_recording(path: Path) -> str | None:
    """Why a file named like a recording cannot be read as one; None for other files (notes,
    images, ...), which a folder may hold beside its recordings."""
    name = path.name.lower()
    if name.endswith((".bag", ".bag.active")):
        kind, fix = "a ROS 1 bag", "it may be damaged beyond its first bytes, or no bag at all"
    elif name.endswith(".mcap"):
        kind, fix = "an MCAP file", "it may be damaged beyond its first bytes, or no MCAP at all"
    elif name.endswith(".db3"):
        return (
            f"{str(path)!r} is a ROS 2 bag's sqlite3 file without the metadata.yaml of its bag "
            "folder beside it; ingest the bag folder it came from, or write its metadata.yaml "
            "with `ros2 bag reindex FOLDER`"
        )
    else:
        return None
    with path.open("rb") as fh:
        head = fh.read(16)
    if not head:
        return f"{str(path)!r} is named like {kind} but is empty (0 bytes)"
    if name.endswith((".bag", ".bag.active")) and head.startswith(b"#ROSBAG V1.2"):
        return (
            f"{str(path)!r} is a ROS 1 bag of format 1.2, which is not supported; bags of "
            "format 1.2 need `rosbag reindex`/`rosbag fix` first"
        )
    return (
        f"{str(path)!r} is named like {kind} but does not start like one (its first bytes: "
        f"{head[:13]!r}); {fix}"
    )
