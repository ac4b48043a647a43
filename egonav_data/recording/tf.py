"""A small tf buffer: static and timed transforms between named frames, and chains of them."""

from __future__ import annotations

from collections import defaultdict, deque

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ..errors import RoleError
from ..geometry import invert, matrix, split
from ..types import PoseTrack
from .decode import PoseSample

HOLD_WARN_S = 0.1
"""A chain's pose that holds an edge's end sample for longer than this (s) is warned of."""


class TfTree:
    """Edges parent -> child, static (one transform) or dynamic (a time series)."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], NDArray[np.float64]] = {}
        self.dynamic: dict[tuple[str, str], list[PoseSample]] = defaultdict(list)
        self.warnings: list[str] = []
        """What `track` had to hold past an edge's samples."""

    def add(self, sample: PoseSample, static: bool) -> bool:
        """Add one transform; False (and nothing added) if it is not finite or not a rotation."""
        parent, child = sample.frame_id.lstrip("/"), sample.child_frame_id.lstrip("/")
        values = np.array((*sample.position_m, *sample.orientation_xyzw))
        if not parent or not child or not np.all(np.isfinite(values)):
            return False
        norm = np.linalg.norm(values[3:])
        if not (1e-6 < norm < np.inf):
            return False
        if static:
            self.static[(parent, child)] = matrix(
                np.array(sample.position_m), np.array(sample.orientation_xyzw)
            )
        else:
            self.dynamic[(parent, child)].append(sample)
        return True

    def frames(self) -> set[str]:
        return {f for edge in (*self.static, *self.dynamic) for f in edge}

    def _parents(self) -> dict[str, str]:
        return {c: p for (p, c) in (*self.static, *self.dynamic)}

    def roots(self) -> list[str]:
        parents = self._parents()
        return sorted(f for f in self.frames() if f not in parents)

    def leaves(self) -> list[str]:
        has_child = {p for (p, _c) in (*self.static, *self.dynamic)}
        return sorted(f for f in self.frames() if f not in has_child)

    def path(self, source: str, target: str) -> list[tuple[str, str, bool]] | None:
        """Edges from `source` to `target` as (parent, child, forward) steps, or None."""
        nbrs: dict[str, list[tuple[str, str, str, bool]]] = defaultdict(list)
        for p, c in (*self.static, *self.dynamic):
            nbrs[p].append((c, p, c, True))
            nbrs[c].append((p, p, c, False))
        prev: dict[str, tuple[str, tuple[str, str, bool]] | None] = {source: None}
        queue = deque([source])
        while queue:
            f = queue.popleft()
            if f == target:
                break
            for nxt, p, c, fwd in nbrs[f]:
                if nxt not in prev:
                    prev[nxt] = (f, (p, c, fwd))
                    queue.append(nxt)
        if target not in prev:
            return None
        steps: list[tuple[str, str, bool]] = []
        node = target
        while prev[node] is not None:
            back, step = prev[node]  # type: ignore[misc]
            steps.append(step)
            node = back
        return steps[::-1]

    def static_transform(self, source: str, target: str) -> NDArray[np.float64] | None:
        """T_source_target (4, 4) through static edges (dynamic ones at their first sample)."""
        steps = self.path(source.lstrip("/"), target.lstrip("/"))
        if steps is None:
            return None
        out = np.eye(4)
        for p, c, fwd in steps:
            edge = self.static.get((p, c))
            if edge is None:
                s = self.dynamic[(p, c)][0]
                edge = matrix(np.array(s.position_m), np.array(s.orientation_xyzw))
            out = out @ (edge if fwd else invert(edge))
        return out

    def track(self, world: str, body: str) -> PoseTrack:
        """T_world_body over time: the chain's dynamic edges, the densest one setting the times.

        Every other dynamic edge of the chain is interpolated at those times between its two
        samples around each (linear in position, slerp in rotation), as tf looks a
        transform up; past its first or last sample it holds that sample, and where that
        holds for more than HOLD_WARN_S the tree's `warnings` say so (edge, count, how far).
        """
        steps = self.path(world, body)
        if steps is None:
            raise RoleError(
                f"tf has no chain from {world!r} to {body!r}; frames seen: "
                f"{', '.join(sorted(self.frames()))}. Set pose_frame/world_frame in the config"
            )
        dyn = [(p, c) for p, c, _ in steps if (p, c) in self.dynamic]
        if not dyn:
            raise RoleError(f"the tf chain {world!r} -> {body!r} never moves (static only)")
        lead = max(dyn, key=lambda e: len(self.dynamic[e]))
        t = np.unique(np.array([s.t_ns for s in self.dynamic[lead]], dtype=np.int64))
        total = np.broadcast_to(np.eye(4), (t.size, 4, 4)).copy()
        for p, c, fwd in steps:
            if (p, c) in self.static:
                edge = np.broadcast_to(self.static[(p, c)], (t.size, 4, 4))
            else:
                edge = self._edge_at((p, c), t)
            total = total @ (edge if fwd else invert(edge))
        pos, quat = split(total)
        return PoseTrack(t, pos, quat)

    def _edge_at(self, edge: tuple[str, str], t: NDArray[np.int64]) -> NDArray[np.float64]:
        """A dynamic edge's transforms (T, 4, 4) at the times t (T,): interpolated between
        its samples (of several at one stamp, the last), held past its ends."""
        by_time = {s.t_ns: s for s in self.dynamic[edge]}
        st = np.array(sorted(by_time), dtype=np.int64)
        pos = np.array([by_time[int(k)].position_m for k in st], dtype=np.float64)
        rot = Rotation.from_quat([by_time[int(k)].orientation_xyzw for k in st])
        if st.size == 1:
            at_pos, at_rot = np.repeat(pos, t.size, axis=0), Rotation.concatenate([rot] * t.size)
        else:
            i = np.clip(np.searchsorted(st, t, side="right") - 1, 0, st.size - 2)
            w = np.clip((t - st[i]) / (st[i + 1] - st[i]), 0.0, 1.0)
            at_pos = pos[i] + w[:, None] * (pos[i + 1] - pos[i])
            step = (rot[i].inv() * rot[i + 1]).as_rotvec()
            at_rot = rot[i] * Rotation.from_rotvec(step * w[:, None])
        held = np.maximum(st[0] - t, t - st[-1])
        far = held > round(HOLD_WARN_S * 1e9)
        if far.any():
            self.warnings.append(
                f"tf edge {edge[0]} -> {edge[1]}: {int(far.sum())} pose(s) of the chain lie "
                f"up to {held.max() / 1e9:.2f} s outside its samples ({st.size}, from "
                f"{(st[0] - t[0]) / 1e9:+.2f} s to {(st[-1] - t[0]) / 1e9:+.2f} s of the "
                "chain's first pose); its first or last sample is held there"
            )
        return matrix(at_pos, at_rot.as_quat())
