"""Plain-file formats: TUM RGB-D and 7-Scenes folders, TUM trajectory files, ETH/UCY tracks.

They have no messages, so the reader makes `native` ones: payloads that are Python objects
(`NativePose`, `NativeImage`, `NativeCameraInfo`) under made-up topic names, so that the rest of
the pipeline treats every format alike.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Hashable, Iterable, Iterator
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import RecordingError
from ..types import CameraIntrinsics, RawMessage, TopicInfo
from .base import RecordingBase, RecordingExtras
from .native import (
    IMAGE_TYPE,
    INFO_TYPE,
    POSE_TYPE,
    R_B_C,
    NativeCameraInfo,
    NativeImage,
    NativePose,
    optical_extrinsic,
)


def _native(topic: str, msgtype: str, t_ns: int, payload: object, loc: Hashable) -> RawMessage:
    return RawMessage(topic, msgtype, t_ns, payload, "native", loc)


class _ListRecording(RecordingBase):
    """A recording held as a list of native messages, made on opening (they are small)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.warnings: list[str] = []
        self._msgs: list[RawMessage] = []
        self._extras = RecordingExtras()

    def extras(self) -> RecordingExtras:
        return self._extras

    def topics(self) -> list[TopicInfo]:
        counts: dict[tuple[str, str], int] = {}
        for m in self._msgs:
            counts[(m.topic, m.msgtype)] = counts.get((m.topic, m.msgtype), 0) + 1
        return [TopicInfo(t, mt, "native", n) for (t, mt), n in counts.items()]

    def messages(
        self, topics: Collection[str] | None = None, peek: Collection[str] = ()
    ) -> Iterator[RawMessage]:
        wanted = None if topics is None else set(topics)
        return (m for m in self._msgs if wanted is None or m.topic in wanted)

    def fetch(self, locators: Iterable[Hashable]) -> Iterator[RawMessage]:
        wanted = set(locators)
        return (m for m in self._msgs if m.locator in wanted)


def _pose_from_matrix(t: NDArray[np.float64]) -> NativePose:
    return NativePose(t[:3, 3].copy(), Rotation.from_matrix(t[:3, :3]).as_quat())


class SevenScenesRecording(_ListRecording):
    """A 7-Scenes sequence: frame-NNNNNN.{color.png|color.jpg, depth.png, pose.txt}.

    Poses are camera-to-world in the optical frame; frame N is at N / 30 s; depth is 16-bit mm
    with 65535 invalid. The body is taken to carry the camera looking straight ahead.
    """

    format = "7scenes"
    FPS = 30.0

    def __init__(self, folder: Path) -> None:
        super().__init__(folder)
        intr_file = folder / "camera-intrinsics.txt"
        if intr_file.exists():
            k = np.loadtxt(intr_file)
            fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
        else:
            fx = fy = 585.0
            cx, cy = 320.0, 240.0
            self.warn(f"{folder}: no camera-intrinsics.txt, using 7-Scenes' 585/320/240")
        poses = sorted(folder.glob("frame-*.pose.txt"))
        if not poses:
            raise RecordingError(f"{folder} has no frame-NNNNNN.pose.txt files")
        width = height = 0
        r_c_b = R_B_C.T
        for p in poses:
            n = int(re.findall(r"frame-(\d+)", p.name)[0])
            t_ns = round(n / self.FPS * 1e9)
            t_w_c = np.loadtxt(p).reshape(4, 4)
            t_w_b = t_w_c.copy()
            t_w_b[:3, :3] = t_w_c[:3, :3] @ r_c_b
            self._msgs.append(_native("/pose", POSE_TYPE, t_ns, _pose_from_matrix(t_w_b), p.name))
            stem = p.name[: -len(".pose.txt")]
            for suffix in (".color.png", ".color.jpg"):
                c = folder / (stem + suffix)
                if c.exists():
                    self._msgs.append(_native("/color", IMAGE_TYPE, t_ns, NativeImage(c), c.name))
                    break
            d = folder / (stem + ".depth.png")
            if d.exists():
                img = NativeImage(d, 0.001, 65535)
                self._msgs.append(_native("/depth", IMAGE_TYPE, t_ns, img, d.name))
            if not width:
                width, height = 640, 480
        info = NativeCameraInfo(CameraIntrinsics(fx, fy, cx, cy, width, height))
        self._msgs.insert(0, _native("/camera_info", INFO_TYPE, 0, info, "camera_info"))
        self._extras = RecordingExtras(camera_extrinsic=optical_extrinsic())


def _read_rows(path: Path, ncols: int) -> NDArray[np.float64]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        if len(parts) < ncols:
            raise RecordingError(f"{path}: line {line!r} has {len(parts)} fields, expected {ncols}")
        try:
            rows.append([float(v) for v in parts[:ncols]])
        except ValueError:
            raise RecordingError(f"{path}: line {line!r} is not numeric") from None
    return np.array(rows, dtype=np.float64).reshape(-1, ncols)


def _sniff_columns(path: Path) -> int:
    """How many numeric fields the first data line of a text file has (0 if not numeric)."""
    with path.open("r", errors="replace") as fh:
        for line in fh:
            line = line.strip()
            if line and not line.startswith("#"):
                parts = line.replace(",", " ").split()
                try:
                    [float(v) for v in parts]
                except ValueError:
                    return 0
                return len(parts)
    return 0


class TumTrajectoryRecording(_ListRecording):
    """A TUM trajectory file: `timestamp tx ty tz qx qy qz qw` per line (s, m).

    The format holds camera poses T_W_C in the optical frame (x right, y down, z forward), as
    the TUM RGB-D ground truth and the SLAM systems that write it: each is turned into the
    body's T_W_B (x forward, y left, z up) of a body carrying the camera looking straight
    ahead, as the folder formats do. `camera_poses=False` reads a file of body poses as they
    are. TUM RGB-D's world is its motion-capture frame, Z up (the default world_up)."""

    format = "tum-trajectory"

    def __init__(self, path: Path, camera_poses: bool = True) -> None:
        super().__init__(path)
        rows = _read_rows(path, 8)
        self._msgs = self._poses(rows, camera_poses)
        self._extras = RecordingExtras(pose_only=True)

    @staticmethod
    def _poses(rows: NDArray[np.float64], camera_poses: bool) -> list[RawMessage]:
        """Native pose messages of the rows; camera poses turned into the body's (T_W_B =
        T_W_C R_C_B), a non-finite or zero quaternion left for ingest to drop and count."""
        msgs = []
        r_c_b = Rotation.from_matrix(R_B_C.T)
        for i, r in enumerate(rows):
            q = r[4:8]
            if camera_poses and np.all(np.isfinite(q)) and np.linalg.norm(q) > 0:
                q = (Rotation.from_quat(q) * r_c_b).as_quat()
            pose = NativePose(r[1:4].copy(), q)
            msgs.append(_native("/pose", POSE_TYPE, round(r[0] * 1e9), pose, ("pose", i)))
        return msgs


class TumFolderRecording(_ListRecording):
    """A TUM RGB-D folder: rgb.txt, depth.txt, groundtruth.txt (camera poses, optical frame).

    Depth PNGs hold 5000 units a metre. TUM ships no intrinsics file: set `intrinsics` in the
    config (default: 525, 525, 319.5, 239.5, TUM's ROS default).
    """

    format = "tum-rgbd"

    def __init__(self, folder: Path) -> None:
        super().__init__(folder)
        gt = folder / "groundtruth.txt"
        if not gt.exists():
            raise RecordingError(f"{folder} has no groundtruth.txt; it is not a TUM RGB-D folder")
        msgs = TumTrajectoryRecording._poses(_read_rows(gt, 8), camera_poses=True)
        for name, topic, unit in (("rgb.txt", "/color", None), ("depth.txt", "/depth", 0.0002)):
            listing = folder / name
            if not listing.exists():
                continue
            for line in listing.read_text().splitlines():
                if not line.strip() or line.startswith("#"):
                    continue
                stamp, rel = line.split()[:2]
                img = NativeImage(folder / rel, unit or 0.001, None)
                msgs.append(_native(topic, IMAGE_TYPE, round(float(stamp) * 1e9), img, rel))
        intr = CameraIntrinsics(525.0, 525.0, 319.5, 239.5, 640, 480)
        msgs.insert(0, _native("/camera_info", INFO_TYPE, 0, NativeCameraInfo(intr), "info"))
        self.warn(
            f"{folder}: TUM folders carry no intrinsics; using 525/525/319.5/239.5 unless the "
            "config sets intrinsics"
        )
        self._msgs = msgs
        self._extras = RecordingExtras(camera_extrinsic=optical_extrinsic())


class EthUcyRecording(_ListRecording):
    """A pedestrian track file (Social-GAN format): `frame ped_id x y`, tab-separated, metres.

    Video frames are 25 a second (annotated every 10th: 0.4 s); a sample's time is its frame
    number times 40 ms, exactly, so the annotations fall on the 2.5 Hz grid (multiples of
    0.4 s) wherever the frame numbers are multiples of 10. Each pedestrian is a track of its
    own (a topic `/ped/<id>`), in the ground plane (z = 0); the heading comes from the past
    alone (`heading_from_past`).
    """

    format = "ethucy"
    FRAME_NS = 40_000_000
    """One video frame (1 / 25 s) in ns."""
    STEP_S = 0.4
    STEP_FRAMES = 10
    """Video frames between annotations: the 2.5 Hz of the annotation grid."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        rows = _read_rows(path, 4)
        if rows.shape[0] == 0:
            raise RecordingError(f"{path} has no track rows")
        off_grid = rows[:, 0] % self.STEP_FRAMES != 0
        if off_grid.any():
            self.warn(
                f"{path}: {int(off_grid.sum())} row(s) (the first at frame "
                f"{rows[np.argmax(off_grid), 0]:g}) are not at a multiple of "
                f"{self.STEP_FRAMES} frames: they fall between the 2.5 Hz grid's times, so an "
                "ingest at fps 2.5 refuses the file (a 20 Hz ingest interpolates them)"
            )
        for ped in np.unique(rows[:, 1]):
            track = rows[rows[:, 1] == ped]
            track = track[np.argsort(track[:, 0], kind="stable")]
            t_ns = np.round(track[:, 0] * self.FRAME_NS).astype(np.int64)
            xy = track[:, 2:4]
            yaw = heading_from_past(t_ns, xy)
            quats = Rotation.from_euler("z", yaw[:, None]).as_quat()
            topic = f"/ped/{int(ped)}"
            for i in range(track.shape[0]):
                pose = NativePose(np.array([xy[i, 0], xy[i, 1], 0.0]), quats[i])
                self._msgs.append(_native(topic, POSE_TYPE, int(t_ns[i]), pose, (topic, i)))
        self._extras = RecordingExtras(pose_period_s=self.STEP_S, multi_track=True, pose_only=True)


MIN_SPEED_MPS = 0.1
"""Below this speed a pedestrian is taken to stand: the heading is held, not re-estimated
from a displacement that is annotation noise."""


def heading_from_past(t_ns: NDArray[np.int64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """Yaw (rad) of each sample of a 2-D track (N,), from the past alone: the direction of the
    last displacement, p_i - p_{i-1}, where it is faster than MIN_SPEED_MPS; else the heading
    of the sample before (held while standing). No future position enters: changing sample j
    changes no yaw before j.

    The first sample, and every one before the first move, has no past displacement; its yaw
    is 0 (the world's +X), a convention, not an estimate. Rows with equal times (a repeated
    annotation, dropped by ingest) count as standing."""
    n = xy.shape[0]
    yaw = np.zeros(n)
    if n < 2:
        return yaw
    d = np.diff(xy, axis=0)
    dt_s = np.diff(t_ns).astype(np.float64) / 1e9
    moving = (dt_s > 0) & (np.linalg.norm(d, axis=1) > MIN_SPEED_MPS * dt_s)
    step_yaw = np.arctan2(d[:, 1], d[:, 0])
    last = np.maximum.accumulate(np.where(moving, np.arange(n - 1), -1))  # latest move <= i
    yaw[1:] = np.where(last >= 0, step_yaw[np.maximum(last, 0)], 0.0)
    return yaw


def sniff_text(path: Path) -> type[_ListRecording] | None:
    """TUM trajectory (8 numeric fields) or ETH/UCY tracks (4)."""
    cols = _sniff_columns(path)
    if cols == 8:
        return TumTrajectoryRecording
    if cols == 4:
        return EthUcyRecording
    return None
