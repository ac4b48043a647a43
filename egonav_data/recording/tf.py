"""A small tf buffer: static and timed transforms between named frames, and chains of them."""

from __future__ import annotations

from collections import defaultdict, deque

import numpy as np
from numpy.typing import NDArray

from ..errors import RoleError
from ..geometry import invert, matrix, split
from ..types import PoseTrack
from .decode import PoseSample


class TfTree:
    """Edges parent -> child, static (one transform) or dynamic (a time series)."""

    def __init__(self) -> None:
        self.static: dict[tuple[str, str], NDArray[np.float64]] = {}
        self.dynamic: dict[tuple[str, str], list[PoseSample]] = defaultdict(list)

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

        Other dynamic edges on the chain are taken at their nearest earlier sample.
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
        lead_s = sorted(self.dynamic[lead], key=lambda s: s.t_ns)
        t = np.array([s.t_ns for s in lead_s], dtype=np.int64)
        total = np.broadcast_to(np.eye(4), (t.size, 4, 4)).copy()
        for p, c, fwd in steps:
            if (p, c) in self.static:
                edge = np.broadcast_to(self.static[(p, c)], (t.size, 4, 4))
            else:
                series = sorted(self.dynamic[(p, c)], key=lambda s: s.t_ns)
                st = np.array([s.t_ns for s in series], dtype=np.int64)
                idx = np.clip(np.searchsorted(st, t, side="right") - 1, 0, st.size - 1)
                pos = np.array([series[i].position_m for i in idx])
                quat = np.array([series[i].orientation_xyzw for i in idx])
                edge = matrix(pos, quat)
            total = total @ (edge if fwd else invert(edge))
        pos, quat = split(total)
        return PoseTrack(t, pos, quat)
