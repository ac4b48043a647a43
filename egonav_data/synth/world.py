"""Procedural worlds: a route of segments (corridors, outdoor paths, plazas, stairs) with forks,
rasterised to a grid of walkable cells, furnished, and turned into one triangle mesh.

The grid is the truth the walker and the tests use (what is walkable, at which floor height,
how far from anything solid); the mesh is what the cameras see, every face tagged with its
class of SPEC §3.3 and a material for its texture.
"""

from __future__ import annotations

import itertools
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

    kind: str  # corridor | path | plaza | stairs | room | doorway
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
        return self.kind in ("corridor", "stairs", "room", "doorway")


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


@dataclass(frozen=True)
class Mover:
    """A person walking to and fro along a straight stretch: from `start` to `end` and back
    at `speed_mps`, `phase_s` into the cycle at t = 0. Size (along, across, height) in m."""

    start: tuple[float, float]
    end: tuple[float, float]
    speed_mps: float
    phase_s: float
    z_m: float
    color: tuple[int, int, int]
    size: tuple[float, float, float] = (0.3, 0.45, 1.72)

    def position(self, t_s: float) -> tuple[tuple[float, float], float]:
        """Centre (x, y) and heading at time t."""
        a, b = np.array(self.start), np.array(self.end)
        length = float(np.linalg.norm(b - a))
        period = 2 * length / self.speed_mps
        u = ((t_s + self.phase_s) % period) * self.speed_mps
        forward = u <= length
        along = u if forward else 2 * length - u
        p = a + (b - a) * (along / max(length, 1e-9))
        heading = math.atan2(b[1] - a[1], b[0] - a[0]) + (0.0 if forward else math.pi)
        return (float(p[0]), float(p[1])), heading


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
    movers: list[Mover] = field(default_factory=list)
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
            "movers": [vars(m) for m in self.movers],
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
    mid = ((seg.start[0] + seg.end[0]) / 2, (seg.start[1] + seg.end[1]) / 2)
    extra = 4.0 if seg.kind == "path" else 0.0  # grass beside paths
    return _box_corners_2d(
        mid, seg.length_m + 2 * margin, seg.width_m + 2 * (margin + extra), seg.heading_rad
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
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.segments: list[Segment] = []
        self.forks: list[Fork] = []

    def free(self, seg: Segment, ignore_last: int = 1) -> bool:
        fp = _footprint(seg, -0.05)
        others = self.segments[: max(0, len(self.segments) - ignore_last)]
        return not any(_overlaps(fp, _footprint(o, 0.3)) for o in others)

    def add(self, seg: Segment) -> None:
        self.segments.append(seg)


def plan_world(seed: int, route_length_m: float, outdoor_share: float = 0.4) -> World:
    """Grow a route of segments until it is `route_length_m` long, with forks and stubs.

    Deterministic in `seed`. A plan that runs into itself before it is long enough is thrown
    away and planned again from the next sub-seed.
    """
    for attempt in range(50):
        rng = np.random.default_rng([seed, attempt])
        pl = _plan(rng, route_length_m, outdoor_share)
        if pl is not None:
            return _rasterise(seed, pl, _route_polyline(pl.segments), rng)
    raise RuntimeError(f"no world of {route_length_m:.0f} m could be planned from seed {seed}")


def _plan(rng: np.random.Generator, route_length_m: float, outdoor_share: float) -> _Planner | None:
    pl = _Planner(rng)
    pos, heading, z = (0.0, 0.0), 0.0, 0.0
    indoor = bool(rng.random() > outdoor_share)
    pl.add(
        Segment("corridor" if indoor else "path", (-3.0, 0.0), 0.0, 3.0, 2.6 if indoor else 2.4, z)
    )
    total, stuck = 0.0, 0
    while total < route_length_m:
        if stuck > 12:
            return None
        roll = rng.random()
        kind = "corridor" if indoor else "path"
        width = float(rng.uniform(2.2, 3.0)) if indoor else float(rng.uniform(2.0, 2.8))
        if roll < 0.35 and total > 2:
            moved = _fork(pl, pos, heading, z, width, kind)
            if moved is None:
                stuck += 1
                continue
            pos, heading, gained = moved
            total += gained
            if rng.random() < 0.3:
                indoor = not indoor
            stuck = 0
            continue
        if indoor and roll < 0.5 and total > 8:
            n = int(rng.integers(6, 12))
            rise = STEP_RISE_M * n * (1 if rng.random() < 0.5 else -1)
            seg = Segment("stairs", pos, heading, n * STEP_RUN_M, min(width, 2.4), z, rise)
        elif indoor and roll < 0.62 and total > 4:
            room = _room(pl, pos, heading, z, width)
            if room is None:
                stuck += 1
                continue
            pos, gained = room
            total += gained
            stuck = 0
            continue
        elif not indoor and roll < 0.47 and total > 8:
            seg = Segment(
                "plaza", pos, heading, float(rng.uniform(12, 18)), float(rng.uniform(10, 16)), z
            )
        else:
            seg = Segment(kind, pos, heading, float(rng.uniform(5, 12)), width, z)
        landing = Segment(kind, seg.end, heading, 3.0, width, seg.z1_m)
        if seg.kind in ("stairs", "plaza") and not pl.free(landing, ignore_last=0):
            stuck += 1
            continue
        if not pl.free(seg):
            stuck += 1
            continue
        pl.add(seg)
        total += seg.length_m
        pos, z = seg.end, seg.z1_m
        if seg.kind in ("stairs", "plaza"):
            pl.add(landing)
            total += landing.length_m
            pos = landing.end
        stuck = 0
    end = Segment("corridor" if indoor else "path", pos, heading, 6.0, 2.6, z)
    if not pl.free(end):
        return None
    pl.add(end)
    return pl


DOORWAY_WIDTH_M = 1.5


def _room(
    pl: _Planner, pos: tuple[float, float], heading: float, z: float, width: float
) -> tuple[tuple[float, float], float] | None:
    """A room behind a door: doorway, room, doorway, a stretch of corridor; returns where it
    ends and the route length it adds, or None where it does not fit."""
    rng = pl.rng
    length, room_w = float(rng.uniform(6.0, 9.0)), float(rng.uniform(5.0, 7.5))
    d_in = Segment("doorway", pos, heading, 0.3, DOORWAY_WIDTH_M, z)
    room = Segment("room", d_in.end, heading, length, room_w, z)
    d_out = Segment("doorway", room.end, heading, 0.3, DOORWAY_WIDTH_M, z)
    after = Segment("corridor", d_out.end, heading, 3.0, width, z)
    before = len(pl.segments)
    for seg in (d_in, room, d_out, after):
        if not pl.free(seg):  # each piece may touch the one before it
            del pl.segments[before:]
            return None
        pl.add(seg)
    return after.end, 0.6 + length + after.length_m


def _fork(
    pl: _Planner, pos: tuple[float, float], heading: float, z: float, width: float, kind: str
) -> tuple[tuple[float, float], float, float] | None:
    """A junction at `pos` with two branches: the walker takes one by its probability, the
    other becomes a stub. Headings stay within 90 degrees of east so the route goes on.
    Returns (where the chosen branch ends, its heading, route length gained), or None."""
    rng = pl.rng
    fork_kind = str(rng.choice(["T", "Y", "side"], p=[0.4, 0.35, 0.25]))
    rel = {
        "T": (-math.pi / 2, math.pi / 2),
        "Y": (-math.pi / 4, math.pi / 4),
        "side": (0.0, float(rng.choice([-math.pi / 2, math.pi / 2]))),
    }[fork_kind]
    junction = Segment(kind, pos, heading, width, width, z)
    if not pl.free(junction):
        return None
    before = len(pl.segments)
    centre = ((pos[0] + junction.end[0]) / 2, (pos[1] + junction.end[1]) / 2)
    headings = [_wrap(heading + r) for r in rel]
    probs = rng.dirichlet([2.0] * len(headings))
    options = []
    for h in headings:
        start = (centre[0] + width / 2 * math.cos(h), centre[1] + width / 2 * math.sin(h))
        seg = Segment(kind, start, h, float(rng.uniform(6, 10)), width, z)
        fp = _footprint(seg, -0.05)
        clear = not any(_overlaps(fp, _footprint(o, 0.3)) for o in pl.segments[: before - 1])
        options.append((seg, clear, clear and abs(h) <= math.pi / 2 + 1e-6))
    choosable = [i for i, (_s, _clear, ok) in enumerate(options) if ok]
    if not choosable:
        return None
    p = np.array([probs[i] for i in choosable])
    chosen = int(choosable[int(rng.choice(len(choosable), p=p / p.sum()))])
    pl.add(junction)
    pl.forks.append(
        Fork(centre, fork_kind, tuple(headings), tuple(float(v) for v in probs), chosen)
    )
    for i, (seg, clear, _ok) in enumerate(options):
        if i != chosen and clear:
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
    return (
        options[chosen][0].end,
        options[chosen][0].heading_rad,
        width + options[chosen][0].length_m,
    )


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
    mid = ((seg.start[0] + seg.end[0]) / 2, (seg.start[1] + seg.end[1]) / 2)
    corners = _box_corners_2d(mid, seg.length_m, seg.width_m + 2 * widen, seg.heading_rad)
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
        value = {
            "corridor": INDOOR,
            "stairs": STAIRS,
            "path": PATH,
            "plaza": PLAZA,
            "room": INDOOR,
            "doorway": INDOOR,
        }[s.kind]
        _paint_rect(kind, height, origin, s, value)
    world = World(seed, origin, kind, height, pl.segments, pl.forks, [], route)
    world.things = _furnish(world, rng)
    world.movers = _movers(world, rng)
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
    "door_open": (DOOR, 0.9, 0.05, 2.1, (120, 75, 45)),
}


def _furnish(world: World, rng: np.random.Generator) -> list[Thing]:
    things: list[Thing] = []
    fork_pts = np.array([f.position for f in world.forks]).reshape(-1, 2)

    def near_fork(p: tuple[float, float]) -> bool:
        return bool(fork_pts.size) and bool(np.min(np.linalg.norm(fork_pts - p, axis=1)) < 3.5)

    for k, seg in enumerate(world.segments):
        c, s = math.cos(seg.heading_rad), math.sin(seg.heading_rad)
        if seg.kind == "doorway":
            # the door stands open into the room, against the wall beside the doorway
            into_room = k + 1 < len(world.segments) and world.segments[k + 1].kind == "room"
            base = seg.end if into_room else seg.start
            ahead = 0.5 if into_room else -0.5
            side = DOORWAY_WIDTH_M / 2 + 0.05
            p = (base[0] + ahead * c - side * s, base[1] + ahead * s + side * c)
            things.append(_thing("door_open", p, seg.heading_rad, seg.z0_m, rng))
            continue
        if seg.kind == "stairs" or seg.length_m < 4:
            continue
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
            options = {
                "path": ["bench", "bin", "planter", "person"],
                "room": ["bench", "planter", "bin", "person", "bench"],
            }.get(seg.kind, ["bench", "bin", "person", "door", "door"])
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


MOVER_LANE_M = 0.95
"""People walking to and fro keep this far beside a stretch's centre line."""


def _movers(world: World, rng: np.random.Generator) -> list[Mover]:
    """People walking up and down some straight stretches, in a lane beside the centre line,
    clear of the furniture."""
    out = []
    for seg in world.segments:
        if seg.kind not in ("corridor", "path") or seg.length_m < 6 or rng.random() > 0.35:
            continue
        if seg.width_m < 2 * MOVER_LANE_M + 0.1:
            continue
        side = 1 if rng.random() < 0.5 else -1
        c, s = math.cos(seg.heading_rad), math.sin(seg.heading_rad)
        lane = (-side * MOVER_LANE_M * s, side * MOVER_LANE_M * c)
        a = (seg.start[0] + 1.0 * c + lane[0], seg.start[1] + 1.0 * s + lane[1])
        b = (seg.end[0] - 1.0 * c + lane[0], seg.end[1] - 1.0 * s + lane[1])
        pts = np.linspace(a, b, 20)
        if world.clearance_m(pts).min() < 0.3:
            continue
        r, g, bl = (int(v) for v in rng.integers(40, 200, 3))
        out.append(
            Mover(
                a, b, float(rng.uniform(0.9, 1.4)), float(rng.uniform(0, 20)), seg.z0_m, (r, g, bl)
            )
        )
    return out


def _thing(
    kind: str, p: tuple[float, float], heading: float, z: float, rng: np.random.Generator
) -> Thing:
    cls, along, across, height, color = _THINGS[kind]
    jitter = rng.integers(-25, 26, 3)
    r, g, b = (int(np.clip(v + j, 0, 255)) for v, j in zip(color, jitter, strict=True))
    material = M_CLOTH if cls == HUMAN else (M_DOOR if cls == DOOR else M_SOLID)
    return Thing(
        kind,
        cls,
        (float(p[0]), float(p[1])),
        (along, across, height),
        heading,
        z,
        (r, g, b),
        material,
    )


# ------------------------------------------------------------------------------ mesh
_BOX_FACES = np.array(
    [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ],
    np.int32,
)


def _boxes_to_mesh(
    corners_xy: NDArray[np.float64], z0: NDArray[np.float64], z1: NDArray[np.float64]
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Boxes from (N, 4, 2) footprints (counter-clockwise) and (N,) bottoms and tops."""
    n = corners_xy.shape[0]
    v = np.zeros((n, 8, 3), np.float64)
    v[:, :4, :2] = corners_xy
    v[:, 4:, :2] = corners_xy
    v[:, :4, 2] = z0[:, None]
    v[:, 4:, 2] = z1[:, None]
    faces = _BOX_FACES[None, :, :] + (np.arange(n) * 8)[:, None, None]
    return v.reshape(-1, 3).astype(np.float32), faces.reshape(-1, 3).astype(np.int32)


def _rectangles(key: NDArray[np.int64]) -> NDArray[np.int64]:
    """Maximal-ish rectangles of equal non-zero key: rows of (r0, r1, c0, c1, key), inclusive.

    Runs along each row first, then runs of identical runs down the rows."""
    h = key.shape[0]
    padded = np.concatenate([np.zeros((h, 1), key.dtype), key, np.zeros((h, 1), key.dtype)], 1)
    change = np.diff(padded, axis=1) != 0
    rr, cc = np.nonzero(change)
    runs = []
    for r in np.unique(rr):
        cols = cc[rr == r]
        for a, b in itertools.pairwise(cols):
            k = key[r, a]
            if k != 0:
                runs.append((r, a, b - 1, k))
    if not runs:
        return np.zeros((0, 5), np.int64)
    arr = np.array(runs, np.int64)
    order = np.lexsort((arr[:, 0], arr[:, 3], arr[:, 2], arr[:, 1]))
    arr = arr[order]
    out = []
    start = 0
    for i in range(1, len(arr) + 1):
        if (
            i == len(arr)
            or arr[i, 1] != arr[start, 1]
            or arr[i, 2] != arr[start, 2]
            or arr[i, 3] != arr[start, 3]
            or arr[i, 0] != arr[i - 1, 0] + 1
        ):
            out.append((arr[start, 0], arr[i - 1, 0], arr[start, 1], arr[start, 2], arr[start, 3]))
            start = i
    return np.array(out, np.int64)


def build_mesh(world: World) -> None:
    """The triangle mesh of the world with per-face class, material and colour."""
    o = np.array(world.origin)
    parts: list[
        tuple[
            NDArray[np.float64],
            NDArray[np.float64],
            NDArray[np.float64],
            int,
            int,
            tuple[int, int, int],
        ]
    ] = []
    hq = np.round(world.height / 0.01).astype(np.int64)  # centimetres
    kind = world.kind.astype(np.int64)

    def rect_corners(rects: NDArray[np.int64]) -> NDArray[np.float64]:
        x0 = o[0] + rects[:, 2] * CELL_M
        x1 = o[0] + (rects[:, 3] + 1) * CELL_M
        y0 = o[1] + rects[:, 0] * CELL_M
        y1 = o[1] + (rects[:, 1] + 1) * CELL_M
        return np.stack(
            [
                np.stack([x0, y0], 1),
                np.stack([x1, y0], 1),
                np.stack([x1, y1], 1),
                np.stack([x0, y1], 1),
            ],
            axis=1,
        )

    ground = np.isin(world.kind, (*WALKABLE_KINDS, GRASS))
    key = np.where(ground, kind * 100_000 + (hq + 50_000), 0)
    rects = _rectangles(key)
    spec = {
        INDOOR: (FLOOR, M_TILE, (150, 150, 158)),
        PATH: (FLOOR, M_PAVING, (165, 160, 150)),
        GRASS: (TERRAIN, M_GRASS, (70, 125, 55)),
        STAIRS: (STAIR, M_STEP, (175, 170, 165)),
        PLAZA: (FLOOR, M_PAVING, (180, 172, 160)),
    }
    for k, (cls, mat, col) in spec.items():
        sel = rects[rects[:, 4] // 100_000 == k]
        if len(sel) == 0:
            continue
        top = (sel[:, 4] % 100_000 - 50_000) * 0.01
        bottom = top - (1.0 if k == STAIRS else 0.15)
        parts.append((rect_corners(sel), bottom, top, cls, mat, col))

    indoor = np.isin(world.kind, INDOOR_KINDS)
    grown = cv2.dilate(indoor.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    wall = grown & (world.kind == VOID)
    # a wall cell stands on the highest indoor floor next to it
    floor_next = cv2.dilate(
        np.where(indoor, world.height, -1e3).astype(np.float32), np.ones((3, 3), np.uint8)
    )
    wq = np.round(floor_next / 0.01).astype(np.int64)
    rects = _rectangles(np.where(wall, wq + 50_000, 0))
    if len(rects):
        base = ((rects[:, 4] - 50_000) * 0.01).astype(np.float64)
        parts.append(
            (
                rect_corners(rects),
                base - 1.0,
                base + WALL_HEIGHT_M + 0.1,
                WALL,
                M_WALL,
                (205, 195, 175),
            )
        )
    rects = _rectangles(np.where(grown, wq + 50_000, 0))
    if len(rects):
        base = ((rects[:, 4] - 50_000) * 0.01).astype(np.float64)
        parts.append(
            (
                rect_corners(rects),
                base + WALL_HEIGHT_M,
                base + WALL_HEIGHT_M + 0.1,
                OTHER,
                M_CEILING,
                (225, 225, 220),
            )
        )

    # open ground beyond the mapped area (dirt), so that no view ends in a void below the sky
    lo_x, lo_y = o
    hi_x = o[0] + world.kind.shape[1] * CELL_M
    hi_y = o[1] + world.kind.shape[0] * CELL_M
    ground_z = float(world.height.min()) - 0.03
    corners = np.array(
        [
            [
                [lo_x - 60, lo_y - 60],
                [hi_x + 60, lo_y - 60],
                [hi_x + 60, hi_y + 60],
                [lo_x - 60, hi_y + 60],
            ]
        ]
    )
    parts.append(
        (corners, np.array([ground_z - 0.1]), np.array([ground_z]), TERRAIN, M_DIRT, (120, 100, 75))
    )

    for t in world.things:
        corners = _box_corners_2d(t.center, t.size[0], t.size[1], t.yaw_rad)[None]
        zt = np.array([t.z_m + t.size[2]])
        parts.append((corners, np.array([t.z_m]), zt, t.cls, t.material, t.color))

    verts, faces, fcls, fmat, fcol = [], [], [], [], []
    n = 0
    for corners, z0, z1, cls, mat, col in parts:
        v, f = _boxes_to_mesh(corners, np.asarray(z0, np.float64), np.asarray(z1, np.float64))
        verts.append(v)
        faces.append(f + n)
        n += len(v)
        fcls.append(np.full(len(f), cls, np.uint8))
        fmat.append(np.full(len(f), mat, np.uint8))
        fcol.append(np.tile(np.array(col, np.uint8), (len(f), 1)))
    world.mesh_vertices = np.concatenate(verts)
    world.mesh_faces = np.concatenate(faces)
    world.face_class = np.concatenate(fcls)
    world.face_material = np.concatenate(fmat)
    world.face_color = np.concatenate(fcol)
