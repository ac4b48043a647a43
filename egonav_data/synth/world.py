"""Procedural worlds: a route of segments (corridors, outdoor paths, plazas, stairs) with forks,
rasterised to a grid of walkable cells, furnished, and turned into one triangle mesh.

The grid is the truth the walker and the tests use (what is walkable, at which floor height,
how far from anything solid); the mesh is what the cameras see, every face tagged with its
class of SPEC §3.3 and a material for its texture.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

FLOOR, STAIR, DOOR, WALL, OBSTACLE, HUMAN, TERRAIN, OTHER = range(8)
CELL_M = 0.05
WALL_HEIGHT_M = 2.7
STEP_RISE_M, STEP_RUN_M = 0.16, 0.30

# grid kinds
VOID, INDOOR, PATH, GRASS, STAIRS, PLAZA = range(6)
WALKABLE_KINDS = (INDOOR, PATH, STAIRS, PLAZA)
INDOOR_KINDS = (INDOOR, STAIRS)

# materials (textures in the renderer)
M_TILE, M_PAVING, M_GRASS, M_WALL, M_STEP, M_DOOR, M_CEILING, M_SOLID, M_CLOTH, M_DIRT = range(10)


@dataclass(frozen=True)
class Segment:
    """A straight piece of the network: centre line from `start`, `heading_rad`, `length_m`."""

    kind: str  # corridor | path | plaza | stairs
    start: tuple[float, float]
    heading_rad: float
    length_m: float
    width_m: float
    z0_m: float
    rise_m: float = 0.0  # stairs: total height change over the length
    on_route: bool = True

    @property
    def end(self) -> tuple[float, float]:
        return (
            self.start[0] + self.length_m * math.cos(self.heading_rad),
            self.start[1] + self.length_m * math.sin(self.heading_rad),
        )

    @property
    def z1_m(self) -> float:
        return self.z0_m + self.rise_m

    @property
    def indoor(self) -> bool:
        return self.kind in ("corridor", "stairs")


@dataclass(frozen=True)
class Fork:
    """A junction: the branches' headings, the probability of each, and the one walked."""

    position: tuple[float, float]
    kind: str  # T | Y | side
    headings_rad: tuple[float, ...]
    probabilities: tuple[float, ...]
    chosen: int


@dataclass(frozen=True)
class Thing:
    """A box standing on the floor: centre (x, y), size (along, across, height), yaw, class."""

    kind: str
    cls: int
    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw_rad: float
    z_m: float
    color: tuple[int, int, int]
    material: int = M_SOLID


@dataclass
class World:
    """The grid (kind, floor height, solid), the things in it, the route and its forks."""

    seed: int
    origin: tuple[float, float]
    kind: NDArray[np.int8]
    height: NDArray[np.float32]
    segments: list[Segment]
    forks: list[Fork]
    things: list[Thing]
    route: NDArray[np.float64]
    """(N, 2) centre line the walker follows, metres."""
    mesh_vertices: NDArray[np.float32] = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    mesh_faces: NDArray[np.int32] = field(default_factory=lambda: np.zeros((0, 3), np.int32))
    face_class: NDArray[np.uint8] = field(default_factory=lambda: np.zeros(0, np.uint8))
    face_material: NDArray[np.uint8] = field(default_factory=lambda: np.zeros(0, np.uint8))
    face_color: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    _clearance: NDArray[np.float32] | None = None

    # --------------------------------------------------------------- grid queries
    def cell_of(self, xy: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        c = np.floor((xy[..., 0] - self.origin[0]) / CELL_M).astype(np.int64)
        r = np.floor((xy[..., 1] - self.origin[1]) / CELL_M).astype(np.int64)
        h, w = self.kind.shape
        return np.clip(r, 0, h - 1), np.clip(c, 0, w - 1)

    def floor_height(self, xy: NDArray[np.float64]) -> NDArray[np.float32]:
        r, c = self.cell_of(xy)
        return self.height[r, c]

    def walkable(self) -> NDArray[np.bool_]:
        return np.isin(self.kind, WALKABLE_KINDS) & ~self.solid()

    def solid(self) -> NDArray[np.bool_]:
        """Cells a body cannot be in: walls (indoor edges) and things."""
        out = np.zeros(self.kind.shape, bool)
        indoor = np.isin(self.kind, INDOOR_KINDS)
        grown = cv2.dilate(indoor.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        out |= grown & (self.kind == VOID)
        for t in self.things:
            out |= self._thing_mask(t)
        return out

    def clearance_m(self, xy: NDArray[np.float64]) -> NDArray[np.float32]:
        """Distance (m) from points to the nearest cell that is solid or not walkable."""
        if self._clearance is None:
            free = self.walkable().astype(np.uint8)
            self._clearance = cv2.distanceTransform(free, cv2.DIST_L2, 5) * np.float32(CELL_M)
        r, c = self.cell_of(xy)
        return self._clearance[r, c]

    def _thing_mask(self, t: Thing) -> NDArray[np.bool_]:
        mask = np.zeros(self.kind.shape, np.uint8)
        corners = _box_corners_2d(t.center, t.size[0], t.size[1], t.yaw_rad)
        px = np.stack(
            [(corners[:, 0] - self.origin[0]) / CELL_M, (corners[:, 1] - self.origin[1]) / CELL_M],
            axis=1,
        )
        cv2.fillConvexPoly(mask, np.round(px).astype(np.int32), 1)
        return mask > 0

    def layout(self) -> dict[str, Any]:
        """The scene for the sidecar: segments, forks, things, route."""
        return {
            "cell_m": CELL_M,
            "origin": list(self.origin),
            "segments": [vars(s) | {"end": list(s.end)} for s in self.segments],
            "forks": [vars(f) for f in self.forks],
            "things": [vars(t) for t in self.things],
        }


def _box_corners_2d(
    center: tuple[float, float], along: float, across: float, yaw: float
) -> NDArray[np.float64]:
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-along, -across], [along, -across], [along, across], [-along, across]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + np.array(center)


# ------------------------------------------------------------------------------ planning
def _footprint(seg: Segment, margin: float) -> NDArray[np.float64]:
    """The 2-D corners of a segment's rectangle grown by `margin` on every side."""
    c, s = math.cos(seg.heading_rad), math.sin(seg.heading_rad)
    mid = ((seg.start[0] + seg.end[0]) / 2, (seg.start[1] + seg.end[1]) / 2)
    extra = 4.0 if seg.kind == "path" else 0.0  # grass beside paths
    return (
        _box_corners_2d(
            mid, seg.length_m + 2 * margin, seg.width_m + 2 * (margin + extra), seg.heading_rad
        )
        if c or s
        else np.zeros((4, 2))
    )


def _overlaps(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    """Separating-axis test of two convex quadrilaterals."""
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


class _Planner:
    def __init__(self, rng: np.random.Generator, outdoor_share: float) -> None:
        self.rng = rng
        self.outdoor_share = outdoor_share
        self.segments: list[Segment] = []
        self.forks: list[Fork] = []

    def free(self, seg: Segment, ignore_last: int = 1) -> bool:
        fp = _footprint(seg, -0.05)
        others = self.segments[: max(0, len(self.segments) - ignore_last)]
        return not any(_overlaps(fp, _footprint(o, 0.3)) for o in others)

    def add(self, seg: Segment) -> None:
        self.segments.append(seg)


def plan_world(seed: int, route_length_m: float, outdoor_share: float = 0.4) -> World:
    """Grow a route of segments until it is `route_length_m` long, with forks and stubs."""
    rng = np.random.default_rng(seed)
    pl = _Planner(rng, outdoor_share)
    pos, heading, z = (0.0, 0.0), 0.0, 0.0
    indoor = rng.random() > outdoor_share
    total = 0.0
    pl.add(
        Segment("corridor" if indoor else "path", (-3.0, 0.0), 0.0, 3.0, 2.6 if indoor else 2.4, z)
    )
    while total < route_length_m:
        roll = rng.random()
        kind = "corridor" if indoor else "path"
        width = float(rng.uniform(2.2, 3.0)) if indoor else float(rng.uniform(2.0, 2.8))
        if indoor and roll < 0.15 and total > 8:
            n = int(rng.integers(6, 12))
            rise = STEP_RISE_M * n * (1 if rng.random() < 0.5 else -1)
            seg = Segment("stairs", pos, heading, n * STEP_RUN_M, min(width, 2.4), z, rise)
        elif not indoor and roll < 0.12 and total > 8:
            seg = Segment(
                "plaza", pos, heading, float(rng.uniform(12, 18)), float(rng.uniform(10, 16)), z
            )
        elif roll < 0.45 and total > 5:
            pos, heading = _fork(pl, pos, heading, z, width, kind)
            indoor = indoor if rng.random() > 0.25 else not indoor
            continue
        else:
            seg = Segment(kind, pos, heading, float(rng.uniform(5, 12)), width, z)
        if not pl.free(seg):
            pos, heading = _fork(pl, pos, heading, z, width, kind)
            continue
        pl.add(seg)
        total += seg.length_m
        pos, z = seg.end, seg.z1_m
        if seg.kind in ("stairs", "plaza"):
            pl.add(Segment(kind, pos, heading, 3.0, width, z))
            total += 3.0
            pos = pl.segments[-1].end
    pl.add(Segment("corridor" if indoor else "path", pos, heading, 6.0, 2.6, z))
    route = _route_polyline(pl.segments)
    return _rasterise(seed, pl, route, rng)


def _fork(
    pl: _Planner, pos: tuple[float, float], heading: float, z: float, width: float, kind: str
) -> tuple[tuple[float, float], float]:
    """A junction at `pos`: two or three branches; the walker takes one by its probability,
    the others become stubs. Headings stay within 90 degrees of east so the route goes on."""
    rng = pl.rng
    fork_kind = str(rng.choice(["T", "Y", "side"], p=[0.4, 0.35, 0.25]))
    rel = {
        "T": (-math.pi / 2, math.pi / 2),
        "Y": (-math.pi / 4, math.pi / 4),
        "side": (0.0, float(rng.choice([-math.pi / 2, math.pi / 2]))),
    }[fork_kind]
    # a square junction box so branches meet cleanly
    jl = width
    junction = Segment(kind, pos, heading, jl, width, z)
    centre = ((pos[0] + junction.end[0]) / 2, (pos[1] + junction.end[1]) / 2)
    headings = [_wrap(heading + r) for r in rel]
    probs = rng.dirichlet([2.0] * len(headings))
    allowed = [abs(h) <= math.pi / 2 + 1e-6 for h in headings]
    options = []
    for h, ok in zip(headings, allowed, strict=True):
        start = (centre[0] + width / 2 * math.cos(h), centre[1] + width / 2 * math.sin(h))
        seg = Segment(kind, start, h, float(rng.uniform(6, 10)), width, z)
        options.append((seg, ok and pl.free(seg, ignore_last=0)))
    if not pl.free(junction):
        # no room: go straight on with a plain segment
        return pos, heading
    pl.add(junction)
    choosable = [i for i, (_s, ok) in enumerate(options) if ok]
    if not choosable:
        pl.segments.pop()
        return pos, heading
    p = np.array([probs[i] for i in choosable])
    chosen = int(choosable[int(rng.choice(len(choosable), p=p / p.sum()))])
    pl.forks.append(
        Fork(centre, fork_kind, tuple(headings), tuple(float(v) for v in probs), chosen)
    )
    for i, (seg, _ok) in enumerate(options):
        if i != chosen and pl.free(seg, ignore_last=0):
            pl.add(
                Segment(
                    seg.kind,
                    seg.start,
                    seg.heading_rad,
                    seg.length_m,
                    seg.width_m,
                    z,
                    on_route=False,
                )
            )
    pl.add(options[chosen][0])
    return options[chosen][0].end, options[chosen][0].heading_rad


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _route_polyline(segments: list[Segment]) -> NDArray[np.float64]:
    pts = []
    for s in segments:
        if not s.on_route:
            continue
        n = max(2, int(s.length_m / 0.1))
        t = np.linspace(0.0, 1.0, n)
        pts.append(
            np.stack(
                [
                    s.start[0] + t * (s.end[0] - s.start[0]),
                    s.start[1] + t * (s.end[1] - s.start[1]),
                ],
                axis=1,
            )
        )
    return np.concatenate(pts)


# ------------------------------------------------------------------------------ raster
def _paint_rect(
    kind: NDArray[np.int8],
    height: NDArray[np.float32],
    origin: tuple[float, float],
    seg: Segment,
    value: int,
    widen: float = 0.0,
    only_void: bool = False,
) -> None:
    corners = (
        _footprint(
            Segment(
                seg.kind,
                seg.start,
                seg.heading_rad,
                seg.length_m,
                seg.width_m + 2 * widen,
                seg.z0_m,
            ),
            0.0,
        )
        if seg.kind != "path"
        else _box_corners_2d(
            ((seg.start[0] + seg.end[0]) / 2, (seg.start[1] + seg.end[1]) / 2),
            seg.length_m,
            seg.width_m + 2 * widen,
            seg.heading_rad,
        )
    )
    px = np.round(
        np.stack(
            [(corners[:, 0] - origin[0]) / CELL_M, (corners[:, 1] - origin[1]) / CELL_M], axis=1
        )
    ).astype(np.int32)
    mask = np.zeros(kind.shape, np.uint8)
    cv2.fillConvexPoly(mask, px, 1)
    m = mask > 0
    if only_void:
        m &= kind == VOID
    kind[m] = value
    if seg.kind == "stairs":
        rr, cc = np.nonzero(m)
        x = origin[0] + (cc + 0.5) * CELL_M
        y = origin[1] + (rr + 0.5) * CELL_M
        along = (x - seg.start[0]) * math.cos(seg.heading_rad) + (y - seg.start[1]) * math.sin(
            seg.heading_rad
        )
        steps = np.clip(np.floor(along / STEP_RUN_M), 0, round(seg.length_m / STEP_RUN_M) - 1)
        sign = 1.0 if seg.rise_m >= 0 else -1.0
        height[rr, cc] = seg.z0_m + sign * STEP_RISE_M * (steps + 1)
        if seg.rise_m < 0:
            height[rr, cc] = seg.z0_m + sign * STEP_RISE_M * steps
    else:
        height[m] = seg.z0_m


def _rasterise(
    seed: int, pl: _Planner, route: NDArray[np.float64], rng: np.random.Generator
) -> World:
    pts = np.concatenate([_footprint(s, 6.0) for s in pl.segments])
    lo = pts.min(axis=0)
    hi = pts.max(axis=0)
    origin = (float(np.floor(lo[0])), float(np.floor(lo[1])))
    w = int(np.ceil((hi[0] - origin[0]) / CELL_M)) + 1
    h = int(np.ceil((hi[1] - origin[1]) / CELL_M)) + 1
    kind = np.zeros((h, w), np.int8)
    height = np.zeros((h, w), np.float32)
    for s in pl.segments:
        if s.kind == "path":
            _paint_rect(kind, height, origin, s, GRASS, widen=3.0, only_void=True)
    for s in pl.segments:
        value = {"corridor": INDOOR, "stairs": STAIRS, "path": PATH, "plaza": PLAZA}[s.kind]
        _paint_rect(kind, height, origin, s, value)
    world = World(seed, origin, kind, height, pl.segments, pl.forks, [], route)
    world.things = _furnish(world, rng)
    world._clearance = None
    return world


# ------------------------------------------------------------------------------ furniture
_THINGS = {  # kind: (class, along, across, height, colour, on which segments)
    "bench": (OBSTACLE, 1.6, 0.5, 0.45, (120, 80, 50)),
    "bin": (OBSTACLE, 0.45, 0.45, 0.9, (60, 70, 60)),
    "planter": (OBSTACLE, 0.8, 0.8, 0.7, (150, 110, 80)),
    "person": (HUMAN, 0.45, 0.3, 1.72, (70, 60, 140)),
    "pillar": (WALL, 0.5, 0.5, WALL_HEIGHT_M, (190, 185, 175)),
    "door": (DOOR, 1.0, 0.06, 2.1, (110, 70, 40)),
}


def _furnish(world: World, rng: np.random.Generator) -> list[Thing]:
    things: list[Thing] = []
    fork_pts = np.array([f.position for f in world.forks]).reshape(-1, 2)

    def near_fork(p: tuple[float, float]) -> bool:
        return bool(fork_pts.size) and bool(np.min(np.linalg.norm(fork_pts - p, axis=1)) < 3.5)

    for seg in world.segments:
        if seg.kind == "stairs" or seg.length_m < 4:
            continue
        c, s = math.cos(seg.heading_rad), math.sin(seg.heading_rad)
        if seg.kind == "plaza":
            for a in np.arange(2.0, seg.length_m - 1.5, 4.0):
                for side in (-1, 1):
                    off = side * float(rng.uniform(2.5, seg.width_m / 2 - 1.0))
                    p = (seg.start[0] + a * c - off * s, seg.start[1] + a * s + off * c)
                    kind = "pillar" if rng.random() < 0.6 else "planter"
                    things.append(_thing(kind, p, seg.heading_rad, seg.z0_m, rng))
            continue
        a = float(rng.uniform(1.5, 3.0))
        while a < seg.length_m - 1.5:
            side = 1 if rng.random() < 0.5 else -1
            options = (
                ["bench", "bin", "planter", "person"]
                if seg.kind == "path"
                else ["bench", "bin", "person", "door", "door"]
            )
            kind = str(rng.choice(options))
            depth = _THINGS[kind][2]
            off = side * (seg.width_m / 2 - depth / 2 - (0.0 if kind == "door" else 0.08))
            if kind == "door":
                off = side * (seg.width_m / 2 + 0.01)
            p = (seg.start[0] + a * c - off * s, seg.start[1] + a * s + off * c)
            if not near_fork(p):
                things.append(_thing(kind, p, seg.heading_rad, seg.z0_m, rng))
            a += float(rng.uniform(2.5, 6.0))
    return things


def _thing(
    kind: str, p: tuple[float, float], heading: float, z: float, rng: np.random.Generator
) -> Thing:
    cls, along, across, height, color = _THINGS[kind]
    jitter = rng.integers(-25, 26, 3)
    col = tuple(int(np.clip(v + j, 0, 255)) for v, j in zip(color, jitter, strict=True))
    material = M_CLOTH if cls == HUMAN else (M_DOOR if cls == DOOR else M_SOLID)
    return Thing(
        kind, cls, (float(p[0]), float(p[1])), (along, across, height), heading, z, col, material
    )  # type: ignore[arg-type]
