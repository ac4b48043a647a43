"""The sliding window of keyframe clouds behind the visual memory (SPEC §3.4).

Each keyframe's cloud is voxel down-sampled once when it comes in. The window at time t holds
the keyframes of the last `window_s` (at most `max_keyframes`). Where keyframes in the window
overlap, a voxel keeps the point of the newest keyframe that saw it (the scene as last seen:
people who walked on are not left behind as ghosts), so the union is down-sampled as a whole
without sorting it again: each keyframe's sorted voxel keys are looked up in the newer ones'.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .panorama import EMPTY_CLASS, RenderCloud
from .pointcloud import PointCloud, voxel_select


@dataclass
class KeyframeCloud:
    """One keyframe's down-sampled cloud as rows, xyz (3, N) and channels R, G, B, class
    (4, N); its sorted voxel keys (empty without a voxel grid); and which of its points no
    newer keyframe of the window covers."""

    index: int
    t_ns: int
    xyz: NDArray[np.float64]
    channels: NDArray[np.uint8]
    keys: NDArray[np.int64]
    alive: NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.xyz.shape[1])


def _covered(keys: NDArray[np.int64], newer: NDArray[np.int64]) -> NDArray[np.bool_]:
    """Which of the sorted `keys` are in the sorted `newer`."""
    if len(newer) == 0 or len(keys) == 0:
        return np.zeros(len(keys), bool)
    at = np.minimum(np.searchsorted(newer, keys), len(newer) - 1)
    return newer[at] == keys


class KeyframeWindow:
    """The keyframe clouds of the last `window_s` before each frame, as one render cloud."""

    def __init__(
        self,
        window_s: float,
        max_keyframes: int,
        voxel_m: float,
        origin_m: NDArray[np.float64] | None = None,
    ) -> None:
        self.window_ns = round(window_s * 1e9)
        self.max_keyframes = max_keyframes
        self.voxel_m = voxel_m
        self.origin_m = origin_m
        self._pending: deque[KeyframeCloud] = deque()  # added, not yet in the window
        self._members: list[KeyframeCloud] = []
        self._cloud = RenderCloud.from_arrays(np.zeros((0, 3)))

    def add(self, index: int, t_ns: int, cloud: PointCloud) -> KeyframeCloud:
        """A keyframe's cloud (in the world frame), down-sampled here; keyframes in time order."""
        if self.voxel_m > 0:
            keep, keys = voxel_select(cloud.points_m, self.voxel_m, self.origin_m)
            cloud = cloud.take(keep)
        else:
            keys = np.zeros(0, np.int64)
        channels = np.empty((4, len(cloud)), np.uint8)
        channels[:3] = cloud.rgb.T
        channels[3] = cloud.classes
        kc = KeyframeCloud(
            index,
            t_ns,
            np.ascontiguousarray(cloud.points_m.T),
            channels,
            keys,
            np.ones(len(cloud), bool),
        )
        self._pending.append(kc)
        return kc

    def at(self, t_ns: int) -> tuple[RenderCloud, bool]:
        """The window's cloud for a frame at `t_ns` (frames in time order), and whether it
        changed since the last call."""
        members = [m for m in self._members if m.t_ns > t_ns - self.window_ns]
        changed = len(members) != len(self._members)
        while self._pending and self._pending[0].t_ns <= t_ns:
            new = self._pending.popleft()
            if new.t_ns <= t_ns - self.window_ns:
                continue  # came and went between two frames
            if len(new.keys):
                for m in members:  # the newest keyframe wins the voxels it shares
                    m.alive &= ~_covered(m.keys, new.keys)
            members.append(new)
            changed = True
        if len(members) > self.max_keyframes:
            members = members[-self.max_keyframes :]
            changed = True
        self._members = members
        if changed:
            self._cloud = self._render_cloud()
        return self._cloud, changed

    @property
    def keyframe_indices(self) -> list[int]:
        return [m.index for m in self._members]

    def _render_cloud(self) -> RenderCloud:
        counts = [int(np.count_nonzero(m.alive)) for m in self._members]
        n = sum(counts)
        xyz = np.empty((3, n))
        channels = np.empty((4, n + 1), np.uint8)
        s = 0
        for m, count in zip(self._members, counts, strict=True):
            e = s + count
            if count == len(m):
                xyz[:, s:e] = m.xyz
                channels[:, s:e] = m.channels
            else:
                np.compress(m.alive, m.xyz, axis=1, out=xyz[:, s:e])
                np.compress(m.alive, m.channels, axis=1, out=channels[:, s:e])
            s = e
        channels[:3, n] = 0
        channels[3, n] = EMPTY_CLASS
        return RenderCloud(xyz, channels)
