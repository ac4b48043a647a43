"""Windows: the model's samples (SPEC §5), over one or several dataset folders.

A window at frame t holds the `past_steps` states t-(P-1)k .. t and the `future_steps` states
t+k .. t+Fk, all in the ego frame E(t), where k is the dataset's frames per model step
(`fps / rate_hz`: 1 for the 20 Hz model on a 20 Hz dataset). A window never crosses a segment
or a track: its frames are one contiguous run of equal `(track_id, segment_id)`. Recordings,
not windows, are split into train / val / test: a recording's marker names its split where it
has one (synthetic recordings, `egonav-ingest --split`); the others are assigned by a seeded
hash of their id, so that adding a recording never moves another.

With a latent cache (`LatentCache`) a window also holds the VM latent at t and the latents of
the future frames; with `panoramas=True` it holds the (5, 180, 360) panorama at t.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from egonav_data import SPLITS, DatasetReader, atomic_path, span_ids, write_json_atomic

from .config import ModelConfig
from .errors import ConfigError

__all__ = [
    "LatentCache",
    "RecordingKey",
    "WindowError",
    "WindowSpec",
    "Windows",
    "assign_splits",
    "augment_states",
    "ego_states_batch",
    "mirror_panoramas",
    "mirror_windows",
    "pose_only_recordings",
]

SPLIT_FRACTIONS = (0.8, 0.1, 0.1)
"""Shares of train, val and test for recordings whose marker names no split."""


class WindowError(ConfigError):
    """The data cannot give windows as configured (too short, no VM, not finite)."""


@dataclass(frozen=True, order=True)
class RecordingKey:
    """A recording of one of the dataset folders a run reads."""

    dataset: str
    recording_id: str

    def __str__(self) -> str:
        return f"{self.recording_id} ({self.dataset})"


@dataclass(frozen=True)
class WindowSpec:
    """Which frames a window takes: horizons in model steps, the model's rate, the stride
    between windows (in model steps)."""

    past_steps: int
    future_steps: int
    rate_hz: float
    stride: int = 1

    def __post_init__(self) -> None:
        for name in ("past_steps", "future_steps", "stride"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        if not (0 < self.rate_hz < math.inf):
            raise ConfigError(f"rate_hz must be positive, got {self.rate_hz}")

    @classmethod
    def from_config(cls, cfg: ModelConfig) -> WindowSpec:
        return cls(cfg.past_steps, cfg.future_steps, cfg.rate_hz, cfg.train.window_stride)

    def frame_step(self, fps: float) -> int:
        """Dataset frames per model step; a rate that does not divide the dataset's is refused."""
        k = fps / self.rate_hz
        if abs(k - round(k)) > 1e-6 or round(k) < 1:
            raise ConfigError(
                f"the model's rate_hz {self.rate_hz} does not divide the dataset's {fps} frames "
                f"per second; use a rate of {fps} / n (e.g. {fps / max(1, round(k)):g})"
            )
        return round(k)

    @property
    def seconds(self) -> float:
        """The span of one window: past and future, in seconds."""
        return (self.past_steps + self.future_steps) / self.rate_hz


def assign_splits(readers: Sequence[DatasetReader], seed: int = 0) -> dict[RecordingKey, str]:
    """The split of every done recording of these datasets: its marker's where it has one,
    else a seeded hash of its id into train / val / test at SPLIT_FRACTIONS."""
    out = {}
    edges = np.cumsum(SPLIT_FRACTIONS)
    for reader in readers:
        root = str(reader.dataset.root)
        for rid in reader.recordings():
            split = reader.split(rid)
            if split is None:
                h = hashlib.sha256(f"{seed}:{rid}".encode()).digest()
                u = int.from_bytes(h[:8], "big") / 2**64
                split = SPLITS[min(int(np.searchsorted(edges, u, side="right")), 2)]
            out[RecordingKey(root, rid)] = split
    return out


def pose_only_recordings(
    readers: Sequence[DatasetReader],
    keys: Sequence[RecordingKey],
    no_vm: Callable[[RecordingKey], str],
) -> list[RecordingKey]:
    """Of `keys`, those that can have no visual memory: pose only, no keyframes (for a model
    or a score that needs the VM to leave out). One with keyframes but no vm/ raises
    ConfigError(no_vm(key)): egonav-build-vm has not run on it."""
    by_root = {str(r.dataset.root): r for r in readers}
    out = []
    for key in keys:
        reader = by_root[key.dataset]
        if reader.has_panoramas(key.recording_id):
            continue
        if not reader.is_pose_only(key.recording_id):
            raise ConfigError(no_vm(key))
        out.append(key)
    return out


def _yaw_frames(rot: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3, 3) rotations of E in W: the yaw of each body rotation (N, 3, 3) alone."""
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.zeros((len(yaw), 3, 3))
    r[:, 0, 0], r[:, 0, 1], r[:, 1, 0], r[:, 1, 1], r[:, 2, 2] = c, -s, s, c, 1.0
    return r


def ego_states_batch(
    position_m: NDArray[np.float64],
    rotation: NDArray[np.float64],
    origin_position_m: NDArray[np.float64],
    origin_rotation: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(B, T, 9) states in E of each window's origin: positions (B, T, 3) and body rotations
    (B, T, 3, 3) in W; origins (B, 3) and (B, 3, 3) (body rotation at t)."""
    r_we = _yaw_frames(origin_rotation)  # (B, 3, 3)
    r_ew = np.transpose(r_we, (0, 2, 1))
    pos = np.einsum("bij,btj->bti", r_ew, position_m - origin_position_m[:, None, :])
    rot = np.einsum("bij,btjk->btik", r_ew, rotation)
    return np.concatenate([pos, rot[..., :, 0], rot[..., :, 1]], axis=-1)


MIRROR_SIGNS = np.array([1, -1, 1, 1, -1, 1, -1, 1, -1], np.float32)
"""A 9-number state mirrored left to right: the position's y, then of c0 = (3, 4, 5) its y
(M c0), and of c1 = (6, 7, 8) its x and z (-M c1)."""


def mirror_panoramas(panoramas: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(..., 5, 180, 360) panoramas mirrored left to right in their ego frame (y -> -y), a
    copy. Column u holds atan2(x, y) in [u - 90, u - 89) degrees (SPEC §3.4), and the mirror
    takes atan2(x, y) to 180 degrees less it, so column u becomes column 359 - u: the column
    order reversed, exactly (ahead stays between columns 179 and 180, left and right swap)."""
    return np.ascontiguousarray(panoramas[..., ::-1])


_MIRRORED_KEYS = {
    "latent": "latent_mirror",
    "future_latents": "future_latents_mirror",
    "latent_std": "latent_std_mirror",
}
"""A window's latents and the keys of its mirrored panoramas' latents (`Windows(...,
mirrored_latents=True)`)."""


def augment_states(
    batch: dict[str, NDArray[Any]],
    scale: tuple[float, float],
    mirror: bool,
    rng: np.random.Generator,
) -> dict[str, NDArray[Any]]:
    """A training batch's windows scaled and mirrored in their own ego frames (a new dict; the
    arrays it changes are copies). Each window's positions (past and future together) are
    multiplied by a factor drawn log-uniformly from `scale`; with `mirror`, each window is
    mirrored left to right (y -> -y) with probability 1/2, a rotation R becoming M R M for
    M = diag(1, -1, 1), so its 6-d columns (c0, c1) become (M c0, -M c1). Both keep a
    window's ego frame (its last past state stays at the origin, heading +x).

    A mirrored window's scene is mirrored with it: its panorama's columns reversed
    (`mirror_panoramas`), and its VM latents (at t and of the future frames) replaced by the
    latents of the mirrored panoramas, which a batch of `Windows(...,
    mirrored_latents=True)` holds beside its own. A batch with latents but without their
    mirrored twins cannot be mirrored (the VAE is not symmetric: its latent of a mirrored
    panorama is not a flip of the latent) and raises ConfigError. The twins' keys are not
    in the result."""
    n = len(batch["past"])
    out = {k: v for k, v in batch.items() if k not in _MIRRORED_KEYS.values()}
    lo, hi = scale
    factor = np.exp(rng.uniform(np.log(lo), np.log(hi), n)) if hi > lo or lo != 1.0 else None
    flip = rng.random(n) < 0.5 if mirror else None
    for key in ("past", "future"):
        x = np.array(batch[key], np.float32)
        if factor is not None:
            x[..., :3] *= factor[:, None, None].astype(np.float32)
        out[key] = x
    return _mirror(batch, out, flip) if flip is not None else out


def mirror_windows(batch: dict[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    """Every window of a batch mirrored left to right (`augment_states`'s mirror, applied to
    all): its states, its panorama, and its latents swapped for their mirrored twins."""
    out = {k: v for k, v in batch.items() if k not in _MIRRORED_KEYS.values()}
    for key in ("past", "future"):
        out[key] = np.array(batch[key], np.float32)
    return _mirror(batch, out, np.ones(len(batch["past"]), bool))


def _mirror(
    batch: dict[str, NDArray[Any]], out: dict[str, NDArray[Any]], flip: NDArray[np.bool_]
) -> dict[str, NDArray[Any]]:
    """The windows `flip` of `out` (float32 copies of the states) mirrored in place, and
    their scene with them: latents taken from `batch`'s twins, panoramas reversed."""
    for key in ("past", "future"):
        out[key][flip] *= MIRROR_SIGNS
    for key, twin in _MIRRORED_KEYS.items():
        if key not in batch:
            continue
        if twin not in batch:
            raise ConfigError(
                f"a batch with {key!r} is mirrored, but it holds no latents of the mirrored "
                "panoramas; build its Windows with mirrored_latents=True (train.mirror_augment "
                "does), or switch train.mirror_augment off"
            )
        x = np.array(batch[key])
        x[flip] = batch[twin][flip]
        out[key] = x
    if "panorama" in batch:
        pano = np.array(batch["panorama"])
        pano[flip] = mirror_panoramas(pano[flip])
        out["panorama"] = pano
    return out


class LatentCache:
    """VM latents of every frame, per recording, made once per VAE: files
    `<folder>/<vae_sha256[:16]>/<recording>.npy` (N, L) float32 (the posterior means), and
    `<recording>.std.npy` (the posterior standard deviations) where the encoder gives them, with
    a json beside each that names the VAE and the frames they were made from, so that neither a
    new VAE nor a re-ingested recording ever reads stale latents.

    `encode` maps (K, 5, 180, 360) uint8 panoramas to their (K, L) means, or to a pair
    (means, standard deviations). `mirrored=True` (in `latents` and `stds`): the latents of
    the panoramas mirrored left to right (`mirror_panoramas`), for `train.mirror_augment`,
    in files of their own (`<recording>-mirror.npy`)."""

    def __init__(
        self,
        folder: str | Path,
        vae_sha256: str,
        encode: Callable[
            [NDArray[np.uint8]],
            NDArray[np.float32] | tuple[NDArray[np.float32], NDArray[np.float32]],
        ],
        latent_dim: int,
    ) -> None:
        self.folder = Path(folder) / vae_sha256[:16]
        self.vae_sha256 = vae_sha256
        self.encode = encode
        self.latent_dim = latent_dim
        self._loaded: dict[tuple[RecordingKey, bool], NDArray[np.float32]] = {}
        self._stds: dict[tuple[RecordingKey, bool], NDArray[np.float32] | None] = {}

    def _paths(self, key: RecordingKey, mirrored: bool = False) -> tuple[Path, Path]:
        tag = hashlib.sha256(key.dataset.encode()).hexdigest()[:8]
        stem = f"{key.recording_id}-{tag}" + ("-mirror" if mirrored else "")
        return self.folder / f"{stem}.npy", self.folder / f"{stem}.json"

    def stds(
        self, reader: DatasetReader, key: RecordingKey, mirrored: bool = False
    ) -> NDArray[np.float32] | None:
        """(N, L) posterior standard deviations of the recording's frames (None where the
        encoder gives only means)."""
        self.latents(reader, key, mirrored)
        return self._stds[(key, mirrored)]

    def latents(
        self, reader: DatasetReader, key: RecordingKey, mirrored: bool = False
    ) -> NDArray[np.float32]:
        """(N, L) latents of the recording's frames (mirrored: of its mirrored panoramas),
        from the cache or encoded now."""
        slot = (key, mirrored)
        if slot in self._loaded:
            return self._loaded[slot]
        frames_sha = reader.marker(key.recording_id).get("vm", {}).get("frames_sha256")
        stamp: dict[str, Any] = {
            "vae_sha256": self.vae_sha256,
            "frames_sha256": frames_sha,
            "frames": len(reader.frames(key.recording_id)["t_ns"]),
        }
        if mirrored:
            stamp["mirrored"] = True
        npy, meta = self._paths(key, mirrored)
        std_npy = npy.with_suffix(".std.npy")
        if npy.exists() and meta.exists():
            try:
                if json.loads(meta.read_text()) == stamp:
                    shape = (stamp["frames"], self.latent_dim)
                    arr = np.load(npy, allow_pickle=False)
                    std = np.load(std_npy, allow_pickle=False) if std_npy.exists() else None
                    if arr.shape == shape and (std is None or std.shape == shape):
                        self._loaded[slot], self._stds[slot] = arr, std
                        return arr
            except (OSError, ValueError):
                pass  # unreadable: made again below
        arr = np.empty((stamp["frames"], self.latent_dim), np.float32)
        std_arr: NDArray[np.float32] | None = None
        for _, fi, panos in reader.iter_panoramas([key.recording_id]):
            got = self.encode(mirror_panoramas(panos) if mirrored else panos)
            if isinstance(got, tuple):
                if std_arr is None:
                    std_arr = np.zeros_like(arr)
                arr[fi], std_arr[fi] = got
            else:
                arr[fi] = got
        meta.unlink(missing_ok=True)  # the stamp goes last: no stamp, no trust in the rest
        if std_arr is not None:
            with atomic_path(std_npy) as tmp, tmp.open("wb") as f:
                np.save(f, std_arr, allow_pickle=False)
        else:
            std_npy.unlink(missing_ok=True)
        with atomic_path(npy) as tmp, tmp.open("wb") as f:
            np.save(f, arr, allow_pickle=False)
        write_json_atomic(meta, stamp)
        self._loaded[slot], self._stds[slot] = arr, std_arr
        return arr


@dataclass
class _Recording:
    key: RecordingKey
    reader: DatasetReader
    position_m: NDArray[np.float64]
    rotation: NDArray[np.float64]
    latents: NDArray[np.float32] | None = None
    latent_std: NDArray[np.float32] | None = None
    latents_mirror: NDArray[np.float32] | None = None
    latent_std_mirror: NDArray[np.float32] | None = None


class Windows(torch.utils.data.Dataset[dict[str, Any]]):
    """The windows of some recordings (one split of a run's datasets).

    Items are dicts of numpy arrays: `past` (P, 9) and `future` (F, 9) float32 states in E(t);
    with latents, `latent` (L,) at t and `future_latents` (F, L) (and `latent_std` (L,), the
    posterior's standard deviation at t, where the cache holds it); with panoramas, `panorama`
    (5, 180, 360) uint8 at t; and `recording` (index into `recordings`), `frame_index` (t).
    With `mirrored_latents=True` (and a latent cache) also `latent_mirror`,
    `future_latents_mirror` (and `latent_std_mirror`): the same latents of the mirrored
    panoramas, which `augment_states` swaps in for the windows it mirrors.
    `batch(indices)` builds a whole batch at once, vectorised.
    """

    def __init__(
        self,
        datasets: Sequence[str | Path | DatasetReader],
        spec: WindowSpec,
        split: str | None = "train",
        *,
        seed: int = 0,
        latents: LatentCache | None = None,
        panoramas: bool = False,
        recordings: Sequence[RecordingKey] | None = None,
        mirrored_latents: bool = False,
    ) -> None:
        self.spec = spec
        self.readers: list[DatasetReader] = [_reader(d) for d in datasets]
        by_root = {str(r.dataset.root): r for r in self.readers}
        if recordings is None:  # the split's recordings (given: the caller chose them)
            splits = assign_splits(self.readers, seed)
            recordings = sorted(k for k, s in splits.items() if split is None or s == split)
        self.latent_cache = latents
        self.with_panoramas = panoramas
        self.recordings: list[_Recording] = []
        index: list[NDArray[np.int64]] = []
        self.steps: list[int] = []
        longest = (0.0, "")
        for key in recordings:
            reader = by_root[key.dataset]
            k = spec.frame_step(float(reader.dataset.info.get("fps", 20.0)))
            f = reader.frames(key.recording_id)
            pos = np.asarray(f["position_m"], np.float64)
            quat = np.asarray(f["orientation_xyzw"], np.float64)
            _check_finite(key, pos, quat)
            starts = _window_frames(f, k, spec)
            run = _longest_run_s(f)
            if run > longest[0]:
                longest = (run, str(key))
            if (panoramas or latents is not None) and not reader.has_panoramas(key.recording_id):
                if reader.is_pose_only(key.recording_id):
                    raise WindowError(
                        f"recording {key} is pose only (no keyframes), so it has no visual "
                        "memory and none can be built; leave it out, or use a model without "
                        "panoramas (traj_only)"
                    )
                raise WindowError(
                    f"recording {key} has no visual memory; run egonav-build-vm "
                    f"{reader.dataset.root} (or train a model without panoramas)"
                )
            rec = _Recording(key, reader, pos, Rotation.from_quat(quat).as_matrix())
            if latents is not None:
                rec.latents = latents.latents(reader, key)
                rec.latent_std = latents.stds(reader, key)
                if mirrored_latents:
                    rec.latents_mirror = latents.latents(reader, key, mirrored=True)
                    rec.latent_std_mirror = latents.stds(reader, key, mirrored=True)
            self.recordings.append(rec)
            self.steps.append(k)
            index.append(np.stack([np.full(len(starts), len(self.recordings) - 1), starts], 1))
        self.index = np.concatenate(index) if index else np.zeros((0, 2), np.int64)
        if recordings and not len(self.index):
            raise WindowError(
                f"no window of {spec.past_steps} past and {spec.future_steps} future steps at "
                f"{spec.rate_hz:g} Hz fits in the {split or 'chosen'} recordings: one needs "
                f"{spec.seconds:g} s of continuous tracking, and the longest segment is "
                f"{longest[0]:.2f} s ({longest[1]}); record longer walks or shorten the horizons"
            )

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> dict[str, Any]:
        b = self.batch([i])
        return {k: v[0] if isinstance(v, np.ndarray) else v for k, v in b.items()}

    def batch(self, indices: Sequence[int] | NDArray[np.int64]) -> dict[str, NDArray[Any]]:
        """A batch of windows as stacked arrays (see the class docstring), vectorised per
        recording."""
        idx = np.asarray(indices, np.int64).reshape(-1)
        p, f = self.spec.past_steps, self.spec.future_steps
        out: dict[str, NDArray[Any]] = {
            "past": np.empty((len(idx), p, 9), np.float32),
            "future": np.empty((len(idx), f, 9), np.float32),
            "recording": self.index[idx, 0],
            "frame_index": self.index[idx, 1],
        }
        if self.latent_cache is not None:
            dim = self.latent_cache.latent_dim
            out["latent"] = np.empty((len(idx), dim), np.float32)
            out["future_latents"] = np.empty((len(idx), f, dim), np.float32)
            if all(r.latent_std is not None for r in self.recordings):
                out["latent_std"] = np.empty((len(idx), dim), np.float32)
            if self.recordings and all(r.latents_mirror is not None for r in self.recordings):
                for key, twin in _MIRRORED_KEYS.items():
                    if key in out:
                        out[twin] = np.empty_like(out[key])
        if self.with_panoramas:
            out["panorama"] = np.empty((len(idx), 5, 180, 360), np.uint8)
        for r in np.unique(out["recording"]):
            sel = np.flatnonzero(out["recording"] == r)
            rec, k = self.recordings[int(r)], self.steps[int(r)]
            t = out["frame_index"][sel]
            frames = t[:, None] + k * np.arange(-(p - 1), f + 1)[None, :]  # (B, P + F)
            states = ego_states_batch(
                rec.position_m[frames], rec.rotation[frames], rec.position_m[t], rec.rotation[t]
            )
            out["past"][sel] = states[:, :p]
            out["future"][sel] = states[:, p:]
            if rec.latents is not None:
                out["latent"][sel] = rec.latents[t]
                out["future_latents"][sel] = rec.latents[frames[:, p:]]
                if rec.latent_std is not None and "latent_std" in out:
                    out["latent_std"][sel] = rec.latent_std[t]
            if rec.latents_mirror is not None and "latent_mirror" in out:
                out["latent_mirror"][sel] = rec.latents_mirror[t]
                out["future_latents_mirror"][sel] = rec.latents_mirror[frames[:, p:]]
                if rec.latent_std_mirror is not None and "latent_std_mirror" in out:
                    out["latent_std_mirror"][sel] = rec.latent_std_mirror[t]
            if self.with_panoramas:
                out["panorama"][sel] = rec.reader.panoramas(rec.key.recording_id, t)
        return out

    def iter_batches(
        self, batch_size: int, shuffle: bool, generator: np.random.Generator | None = None
    ) -> Iterator[dict[str, NDArray[Any]]]:
        """Batches over every window once (the last one may be short)."""
        order = np.arange(len(self))
        if shuffle:
            (generator or np.random.default_rng()).shuffle(order)
        for s in range(0, len(order), batch_size):
            yield self.batch(order[s : s + batch_size])

    def state_sample(self, max_windows: int = 20_000, seed: int = 0) -> dict[str, NDArray[Any]]:
        """Past and future states (and latents) of up to `max_windows` windows, spread evenly:
        what normalisation statistics are fitted on."""
        n = len(self)
        pick = np.unique(np.linspace(0, n - 1, min(n, max_windows)).round().astype(np.int64))
        keep = ("past", "future", "latent", "future_latents", *_MIRRORED_KEYS.values())
        parts = [self.batch(pick[s : s + 4096]) for s in range(0, len(pick), 4096)]
        return {k: np.concatenate([b[k] for b in parts]) for k in keep if k in parts[0]}


def _reader(d: str | Path | DatasetReader) -> DatasetReader:
    """A reader for a dataset folder; a reader (or one with its methods) as it is."""
    return d if not isinstance(d, str | Path) else DatasetReader(d)


def _check_finite(key: RecordingKey, pos: NDArray[np.float64], quat: NDArray[np.float64]) -> None:
    bad = ~(np.isfinite(pos).all(axis=1) & np.isfinite(quat).all(axis=1))
    if bad.any():
        raise WindowError(
            f"recording {key}: frame {int(np.argmax(bad))} has a non-finite pose "
            f"({int(bad.sum())} frames in all); re-ingest the recording"
        )


def _runs(f: dict[str, NDArray[Any]]) -> list[tuple[int, int]]:
    """[start, end) of each span of frames (one track, one segment) with rising t_ns."""
    t = np.asarray(f["t_ns"], np.int64)
    if len(t) == 0:
        return []
    span = span_ids(f["segment_id"], f.get("track_id"))
    cut = np.flatnonzero((span[1:] != span[:-1]) | (t[1:] <= t[:-1]))
    edges = np.concatenate([[0], cut + 1, [len(t)]])
    return [(int(a), int(b)) for a, b in itertools.pairwise(edges)]


def _window_frames(f: dict[str, NDArray[Any]], k: int, spec: WindowSpec) -> NDArray[np.int64]:
    """The frames t that have P-1 past and F future model steps inside their run, every
    `stride` model steps."""
    out = []
    before, after = (spec.past_steps - 1) * k, spec.future_steps * k
    for a, b in _runs(f):
        first, last = a + before, b - 1 - after
        if last >= first:
            out.append(np.arange(first, last + 1, spec.stride * k, dtype=np.int64))
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _longest_run_s(f: dict[str, NDArray[Any]]) -> float:
    t = np.asarray(f["t_ns"], np.int64)
    runs = _runs(f)
    return max(((t[b - 1] - t[a]) / 1e9 for a, b in runs), default=0.0)
