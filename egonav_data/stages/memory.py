"""The sliding window of keyframe clouds behind the visual memory (SPEC §3.4).

Each keyframe's cloud is thinned once when it comes in (`pointcloud.Thinning`: one point a
cell of its distance band). The window at time t holds the keyframes of the last `window_s`
(at most `max_keyframes`) of the current span, a (track, segment) of the recording: a new span
starts the window afresh. Where keyframes of the window share a cell (the same band and
cell), only the newest keyframe's point is kept: a duplicate of the same place, removed so
that the union stays thinned without sorting it again (each keyframe's sorted keys are looked
up in the newer ones'). This removes no free space: nothing is carved, so a person who walked
on stays where each keyframe saw them until that keyframe leaves the window. The kept point
stands in for the older one within the cell's size, and it stays in the window at least as
long as the older one would have (newer keyframes leave later).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .panorama import EMPTY_CLASS, RenderCloud
from .pointcloud import PointCloud, Thinning


@dataclass
class KeyframeCloud:
    """One keyframe's thinned cloud as rows, xyz (3, N) float32 offsets from the window's
    origin, and channels R, G, B, class (4, N);
    its sorted cell keys (empty where nothing is thinned); which of its points no newer
    keyframe of the window covers; and its span (track, segment)."""

    index: int
    t_ns: int
    span: int
    xyz: NDArray[np.float32]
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
    """The keyframe clouds of the last `window_s` before each frame, as one render cloud of
    float32 offsets from `origin_m` (None: the thinning's origin, else the world's)."""

    def __init__(
        self,
        window_s: float,
        max_keyframes: int,
        thinning: Thinning | None = None,
        origin_m: NDArray[np.float64] | None = None,
    ) -> None:
        self.window_ns = round(window_s * 1e9)
        self.max_keyframes = max_keyframes
        self.thinning = thinning
        if origin_m is None:
            origin_m = np.asarray(thinning.origin_m if thinning else (0.0, 0.0, 0.0))
        self.origin_m = np.asarray(origin_m, np.float64).reshape(3)
        self._span: int | None = None
        self._pending: deque[KeyframeCloud] = deque()  # added, not yet in the window
        self._members: list[KeyframeCloud] = []
        self._cloud = RenderCloud.from_arrays(np.zeros((0, 3)), origin_m=self.origin_m)

    def add(
        self,
        index: int,
        t_ns: int,
        cloud: PointCloud,
        near_m: NDArray[np.float64] | None = None,
        span: int = 0,
    ) -> KeyframeCloud:
        """A keyframe's cloud (in the world frame), thinned here by each point's least
        distance (N,) m to the frames that will render it (None: 0, every point in the
        nearest band); keyframes in the order of the frames, a span's in time order."""
        if self.thinning is not None and self.thinning.cell_deg > 0:
            near = np.zeros(len(cloud)) if near_m is None else near_m
            keep, keys = self.thinning.select(cloud.points_m, near)
            cloud = cloud.take(keep)
        else:
            keys = np.zeros(0, np.int64)
        channels = np.empty((4, len(cloud)), np.uint8)
        channels[:3] = cloud.rgb.T
        channels[3] = cloud.classes
        kc = KeyframeCloud(
            index,
            t_ns,
            span,
            np.ascontiguousarray((cloud.points_m - self.origin_m).T, np.float32),
            channels,
            keys,
            np.ones(len(cloud), bool),
        )
        self._pending.append(kc)
        return kc

    def at(self, t_ns: int, span: int = 0) -> tuple[RenderCloud, bool]:
        """The window's cloud for a frame at `t_ns` of `span` (a span's frames in time
        order), and whether it changed since the last call. Keyframes of another span, added
        before this frame, are gone for good."""
        if span != self._span:
            self._members = [m for m in self._members if m.span == span]
            self._span = span
            changed = True
        else:
            changed = False
        members = [m for m in self._members if m.t_ns > t_ns - self.window_ns]
        changed |= len(members) != len(self._members)
        while self._pending and (self._pending[0].t_ns <= t_ns or self._pending[0].span != span):
            new = self._pending.popleft()
            if new.span != span or new.t_ns <= t_ns - self.window_ns:
                continue  # another span's, or came and went between two frames
            if len(new.keys):
                for m in members:  # the newest keyframe's point stands for a shared cell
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
        xyz = np.empty((3, n), np.float32)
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
        return RenderCloud(xyz, channels, self.origin_m)
