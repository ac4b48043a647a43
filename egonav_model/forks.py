"""Forks of synthetic recordings, in the ego frame: which windows are at a fork, and the
branches open there, so that the evaluation can ask whether the samples cover the branch the
wearer took and every branch that was open (`metrics.branch_coverage`).

Only synthetic recordings know their forks: `egonav-synth` writes the ground truth beside the
recording as `<source>.json` (egonav_data/synth/recording.py), and a dataset recording's
marker names the file it was ingested from (`source`). From that sidecar:

- `branch_choices[f]`: fork f's junction centre `position` (x, y in the synthetic world), its
  `kind`, the `headings_rad` of its options, their `probabilities` and the one `chosen`;
- `scene.segments`: the straight pieces of the scene. An option that fitted has one segment
  starting half the junction's width from the centre along the option's heading
  (`start = centre + width_m / 2 * (cos h, sin h)`, `heading_rad = h`): the chosen one
  `on_route`, the others dead-end stubs. An option that did not fit has none; it is not open
  and is left out of the branches (it is still in `headings_rad`);
- `route.t_s`, `route.position_m`: the walk's ground truth at 20 Hz (s since `start_ns`, m in
  the world), `config.drift_m_per_sqrt_s` the odometry's drift.

A branch is the polyline from the fork centre to its segment's far end (2 vertices, straight),
at the height of the torso as it walked through the junction (the route's z at the frame
nearest the centre; the branches of a fork share one floor). `ForkWindow.branches` holds them
in E(t), `ForkWindow.taken` indexes the chosen one among them.

A window at frame t (with F future model steps of k frames: its last frame e = t + F k) is at
fork f when, on the ground-truth route at the dataset's frame times (planar distances):
  1. the walk passes the fork: its nearest frame of the whole recording, i_f, is within half
     the junction's width of the centre (forks beyond the walk's end are never passed);
  2. the fork is ahead at t and passed within the horizon: t < i_f <= e;
  3. it is at least `min_ahead_m` (1 m) from the body at t (a body already in the junction has
     as good as chosen);
  4. the truth's end (frame e) is on the taken branch and has clearly chosen it: it follows it
     by `branch_assignments` with `min_progress_m + margin_m` and `tolerance_m - margin_m`
     (defaults 1 + 0.5 m past the fork, within 0.5 m of its line), and projects no further
     than the branch's end (a truth past the end would leave the branch's polyline).
So the fork lies between `min_ahead_m` and (the distance walked in the horizon minus
`min_progress_m + margin_m`) ahead, and with the evaluation's own `tolerance_m` and
`min_progress_m` the truth itself always counts as covering the taken branch, and no other
(exactly without drift; up to the alignment's residual with it). A window can be at two forks
(one `ForkWindow` each); the planner puts fork centres 8 m or more apart along the route, more
than a 5 s horizon can take in under these rules.

The world and the dataset's W: the dataset's frames are the odometry, which is the truth when
`drift_m_per_sqrt_s` is 0: then W is the synthetic world, and this is checked (the frames'
positions against the route's at the same times, within `W_TOLERANCE_M`; a dataset whose W
differs, e.g. ingested with a `world_up`, gives no windows and the reason). With drift, W
wanders off the world (x, y and yaw drift, not a rigid motion): each window is aligned through
the route instead, by the rigid planar motion (yaw and x, y shift; z kept) that best maps the
route's positions over the window's future (frames t .. e, where the truth and the branches
are compared) onto the dataset's (least squares); the fit's RMS residual is
`ForkWindow.alignment_rms_m`, and a window whose residual exceeds `max_alignment_rms_m` is left
out (counted in `ForkScan.misaligned`). The branches are then mapped from W into E(t) by the
ego frame of the dataset's body pose at t (`egonav_data.ego_frame`, the transform that
`windows.ego_states_batch` applies to the truth).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from egonav_data import DatasetReader, ego_frame

from . import metrics as M
from .errors import ConfigError
from .windows import WindowSpec, _window_frames

__all__ = ["W_TOLERANCE_M", "ForkScan", "ForkWindow", "fork_windows", "sidecar_path"]

W_TOLERANCE_M = 0.05
"""Without drift, the dataset's frames lie this close (m, 3-D) to the route at the same times
(they are the same poses, interpolated onto the same 20 Hz grid), or W is not the world."""
_MATCH_M = 1e-4
"""A segment starts within this of where a fork's option starts (the sidecar's own floats)."""


@dataclass(frozen=True)
class ForkWindow:
    """A window at a fork. `frame_index`: t, a row of `reader.frames(recording_id)` (the
    `frame_index` of `Windows`). `branches`: the open branches, polylines (m, 3) in E(t), each
    starting at the fork centre, at torso height. `taken`: the index of the walked branch in
    `branches`. `fork_id`: the fork's index in the sidecar's `branch_choices`; `options`: each
    branch's index into that fork's `headings_rad`. `kind`: T, Y or side. `distance_m`:
    planar distance from the body at t to the fork centre; `progress_m`: how far the truth's
    end is along the taken branch; `alignment_rms_m`: the world-to-W fit's residual (0 without
    drift)."""

    frame_index: int
    fork_id: int
    kind: str
    branches: tuple[NDArray[np.float64], ...]
    taken: int
    options: tuple[int, ...]
    distance_m: float
    progress_m: float
    alignment_rms_m: float = 0.0


@dataclass
class ForkScan:
    """The fork windows of one recording, and why there are none where there are none
    (`reason`, one line to print; None when there are windows). Iterating it, or `len`, goes
    over `windows`. `forks`: the forks in the sidecar; `passed`: those the walk goes through;
    `alignment`: "identity" (W is the world, checked) or "route" (drift: aligned per window);
    `misaligned`: windows left out for a poor alignment."""

    recording_id: str
    windows: list[ForkWindow] = field(default_factory=list)
    reason: str | None = None
    sidecar: str | None = None
    forks: int = 0
    passed: int = 0
    alignment: str | None = None
    misaligned: int = 0

    def __iter__(self) -> Iterator[ForkWindow]:
        return iter(self.windows)

    def __len__(self) -> int:
        return len(self.windows)


def sidecar_path(source: str | Path) -> Path:
    """The ground-truth sidecar egonav-synth writes beside a recording: `<source>.json`."""
    return Path(str(source) + ".json")


@dataclass(frozen=True)
class _Fork:
    fork_id: int
    kind: str
    centre: NDArray[np.float64]  # (2,)
    lines: tuple[NDArray[np.float64], ...]  # (2, 2) planar polylines in the world
    options: tuple[int, ...]
    taken: int
    half_width_m: float


def _load_sidecar(reader: DatasetReader, recording_id: str) -> tuple[dict[str, Any] | None, str]:
    """The sidecar's content and its path, or None and the reason there is none."""
    source = reader.marker(recording_id).get("source")
    if not source:
        return None, f"{recording_id}: its marker names no source file, so no sidecar to read"
    path = sidecar_path(source)
    if not path.is_file():
        return None, (
            f"{recording_id}: no ground-truth sidecar {path} (not a synthetic recording, or "
            "the files were moved since ingest)"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"{recording_id}: sidecar {path} is unreadable ({exc})"
    if not isinstance(data, dict) or data.get("tool") != "egonav-synth":
        return None, f"{recording_id}: {path} is not an egonav-synth sidecar"
    for key in ("branch_choices", "scene", "route", "start_ns", "config"):
        if key not in data:
            return None, f"{recording_id}: sidecar {path} has no {key!r}"
    return data, str(path)


def _forks(data: dict[str, Any]) -> tuple[list[_Fork], list[str]]:
    """The sidecar's forks with their open branches (world, planar), and problems found."""
    segments = data["scene"].get("segments", [])
    out: list[_Fork] = []
    problems: list[str] = []
    for fid, choice in enumerate(data["branch_choices"]):
        centre = np.asarray(choice["position"], np.float64)[:2]
        lines: list[NDArray[np.float64]] = []
        options: list[int] = []
        widths: list[float] = []
        taken = None
        for i, h in enumerate(choice["headings_rad"]):
            d = np.array([math.cos(h), math.sin(h)])
            for seg in segments:
                start = np.asarray(seg["start"], np.float64)
                dh = (float(seg["heading_rad"]) - h + math.pi) % (2 * math.pi) - math.pi
                want = centre + float(seg["width_m"]) / 2 * d
                if abs(dh) < 1e-6 and np.linalg.norm(start - want) < _MATCH_M:
                    break
            else:
                continue  # the option did not fit: no segment, not open
            if i == int(choice["chosen"]):
                taken = len(lines)
            lines.append(np.stack([centre, np.asarray(seg["end"], np.float64)[:2]]))
            options.append(i)
            widths.append(float(seg["width_m"]))
        if taken is None:
            problems.append(f"fork {fid}: its chosen branch has no segment in the scene")
            continue
        out.append(
            _Fork(
                fid,
                str(choice["kind"]),
                centre,
                tuple(lines),
                tuple(options),
                taken,
                max(widths) / 2,
            )
        )
    return out, problems


def _route_at(data: dict[str, Any], t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
    """(N, 3) the route's positions (world) at the frames' times."""
    route = data["route"]
    t_s = np.asarray(route["t_s"], np.float64)
    pos = np.asarray(route["position_m"], np.float64)
    q = (np.asarray(t_ns, np.int64) - int(data["start_ns"])) / 1e9
    return np.stack([np.interp(q, t_s, pos[:, j]) for j in range(3)], axis=1)


def _rigid_2d(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
    """T (3, 3) homogeneous planar rigid motion best mapping points a (N, 2) onto b (N, 2)
    (least squares), and the RMS residual (m)."""
    ca, cb = a.mean(axis=0), b.mean(axis=0)
    a0, b0 = a - ca, b - cb
    h = a0.T @ b0
    yaw = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    r = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    t = np.eye(3)
    t[:2, :2], t[:2, 2] = r, cb - r @ ca
    rms = float(np.sqrt(np.mean(np.sum((a0 @ r.T - b0) ** 2, axis=1))))
    return t, rms


def fork_windows(
    reader: DatasetReader,
    recording_id: str,
    spec: WindowSpec,
    *,
    frames: Sequence[int] | NDArray[np.int64] | None = None,
    min_ahead_m: float = 1.0,
    min_progress_m: float = 1.0,
    margin_m: float = 0.5,
    tolerance_m: float = 1.0,
    max_alignment_rms_m: float = 0.25,
) -> ForkScan:
    """The windows of one recording that are at a fork (module docstring: the rule), each with
    its open branches in E(t) and the one taken.

    spec: the windows' horizons and rate, as `Windows` takes them (the dataset's frames per
    model step k follows from its fps). frames: the candidate frame indices t (the
    `frame_index` of the evaluated windows of this recording); None: every window `Windows`
    would make of it with `spec` (its stride included). A candidate without its whole window
    inside one run of frames is refused (ConfigError). `min_progress_m` and `tolerance_m` are
    the ones the coverage will be scored with; `margin_m` is how much more clearly the truth
    must have chosen. Recordings without a sidecar, forks, or a fork the walk passes give no
    windows and a `reason`; none of these raises."""
    for name, v in (
        ("min_ahead_m", min_ahead_m),
        ("min_progress_m", min_progress_m),
        ("margin_m", margin_m),
        ("max_alignment_rms_m", max_alignment_rms_m),
    ):
        if not (math.isfinite(v) and v >= 0):
            raise ConfigError(f"{name} must be 0 or more metres, got {v!r}")
    if not (math.isfinite(tolerance_m) and tolerance_m > margin_m):
        raise ConfigError(f"tolerance_m must exceed margin_m ({margin_m!r} m), got {tolerance_m!r}")
    scan = ForkScan(recording_id)
    f = reader.frames(recording_id)
    k = spec.frame_step(float(reader.dataset.info.get("fps", 20.0)))
    valid = _window_frames(f, k, WindowSpec(spec.past_steps, spec.future_steps, spec.rate_hz))
    if frames is None:
        cand = _window_frames(f, k, spec)
    else:
        given = np.asarray(frames)
        if given.size and given.dtype.kind not in "iu":
            raise ConfigError(
                f"{recording_id}: frames must be integer frame_index values, got "
                f"{str(frames)[:80]!r} ({given.dtype})"
            )
        cand = np.unique(given.astype(np.int64).reshape(-1))
        bad = np.setdiff1d(cand, valid)
        if bad.size:
            raise ConfigError(
                f"{recording_id}: frame {int(bad[0])} ({bad.size} in all) has no whole window of "
                f"{spec.past_steps} past and {spec.future_steps} future steps inside one run of "
                "frames; pass the frame_index of windows `Windows` makes"
            )
    data, where = _load_sidecar(reader, recording_id)
    if data is None:
        scan.reason = where
        return scan
    scan.sidecar = where
    forks, problems = _forks(data)
    scan.forks = len(data["branch_choices"])
    if not scan.forks:
        scan.reason = f"{recording_id}: the synthetic scene has no fork"
        return scan
    if not cand.size:
        scan.reason = (
            f"{recording_id}: no window of {spec.past_steps} past and {spec.future_steps} future "
            "steps to look at"
        )
        return scan
    pos_w = np.asarray(f["position_m"], np.float64)
    quat = np.asarray(f["orientation_xyzw"], np.float64)
    truth = _route_at(data, np.asarray(f["t_ns"], np.int64))  # the world, at the frames' times
    drift = float(data["config"].get("drift_m_per_sqrt_s", 0.0))
    if drift == 0:
        off = float(np.max(np.linalg.norm(pos_w - truth, axis=1))) if len(pos_w) else 0.0
        if off > W_TOLERANCE_M:
            scan.reason = (
                f"{recording_id}: the dataset's world frame is not the synthetic world (the "
                f"frames lie up to {off:.2f} m from the route at the same times; ingested with "
                "a world_up or another pose topic?)"
            )
            return scan
        scan.alignment = "identity"
    else:
        scan.alignment = "route"
    xy = truth[:, :2]
    after = spec.future_steps * k
    for fork in forks:
        dist = np.linalg.norm(xy - fork.centre, axis=1)
        i_f = int(dist.argmin())
        if dist[i_f] > fork.half_width_m:
            continue  # the walk does not go through this junction
        scan.passed += 1
        z = truth[i_f, 2]
        lines_w = [np.column_stack([ln, np.full(len(ln), z)]) for ln in fork.lines]
        ts = cand[(cand < i_f) & (cand + after >= i_f) & (dist[cand] >= min_ahead_m)]
        if not ts.size:
            continue
        got = M.branch_assignments(
            truth[ts + after][:, None],
            lines_w,
            tolerance_m=tolerance_m - margin_m,
            min_progress_m=min_progress_m + margin_m,
        )
        line = fork.lines[fork.taken]
        length = float(np.linalg.norm(line[-1] - line[0]))
        progress = (xy[ts + after] - line[0]) @ ((line[-1] - line[0]) / length)
        keep = (got == fork.taken) & (progress <= length)
        for t, p in zip(ts[keep].tolist(), progress[keep].tolist(), strict=True):
            e = t + after
            rms = 0.0
            if drift == 0:
                lines = lines_w
            else:
                span = slice(t, e + 1)
                t2, rms = _rigid_2d(xy[span], pos_w[span, :2])
                if rms > max_alignment_rms_m:
                    scan.misaligned += 1
                    continue
                dz = float(np.mean(pos_w[span, 2] - truth[span, 2]))
                lines = [
                    np.column_stack([ln[:, :2] @ t2[:2, :2].T + t2[:2, 2], ln[:, 2] + dz])
                    for ln in lines_w
                ]
            t_we = ego_frame(pos_w[t], quat[t])
            r_ew, origin = t_we[:3, :3].T, t_we[:3, 3]
            scan.windows.append(
                ForkWindow(
                    frame_index=t,
                    fork_id=fork.fork_id,
                    kind=fork.kind,
                    branches=tuple((ln - origin) @ r_ew.T for ln in lines),
                    taken=fork.taken,
                    options=fork.options,
                    distance_m=float(dist[t]),
                    progress_m=float(p),
                    alignment_rms_m=rms,
                )
            )
    scan.windows.sort(key=lambda w: (w.frame_index, w.fork_id))
    if not scan.windows:
        why = "; ".join(problems)
        if not scan.passed:
            scan.reason = (
                f"{recording_id}: the walk passes none of the scene's {scan.forks} forks"
                + (f" ({why})" if why else "")
            )
        else:
            scan.reason = (
                f"{recording_id}: no window is at a fork ({scan.passed} of {scan.forks} forks "
                f"passed; none of the {len(cand)} windows sees one between {min_ahead_m:g} m "
                f"ahead and {min_progress_m + margin_m:g} m into the taken branch"
                + (f", {scan.misaligned} left out for a poor alignment" if scan.misaligned else "")
                + ")"
            )
    return scan
