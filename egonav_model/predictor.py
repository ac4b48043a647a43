"""The predictor a robot calls (SPEC §9): past poses and the current panorama in, sampled
futures out, in the world frame and in the ego frame of the last past pose.

    p = Predictor.from_checkpoint("runs/walk")          # a run folder or a checkpoint file
    out = p.predict(past_position_m, past_orientation_xyzw, panorama, n_samples=15)
    out.position_m      # (15, 100, 3) in W

`StreamingPredictor` keeps the last seconds of live poses (any rate) and panoramas and predicts
on demand, resampling the poses onto the model's grid as ingest does (linear in position, slerp
in rotation).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp

from egonav_data import ego_frame

from .checkpoint import Checkpoint, load_checkpoint, load_into
from .config import ModelConfig
from .ego import ortho6d_to_rotation
from .errors import CheckpointError, ConfigError, ShapeError
from .models import FAMILIES, build_model
from .normalize import Normalizer
from .targets import decode_future
from .vae import PanoramaVAE
from .windows import ego_states_batch

__all__ = ["Prediction", "Predictor", "StreamingPredictor"]


@dataclass(frozen=True)
class Prediction:
    """Sampled futures of one window. position_m (n, F, 3) and orientation_xyzw (n, F, 4) in
    the world frame; ego_states (n, F, 9) in E of the last past state, whose pose T_W_E is
    t_world_ego (4, 4); latents (n, F, L) of the predicted future panoramas (None for models
    that predict none) and, when asked for, those panoramas decoded, (n, F, 5, 180, 360)."""

    position_m: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]
    ego_states: NDArray[np.float64]
    t_world_ego: NDArray[np.float64]
    latents: NDArray[np.float32] | None = None
    panoramas: NDArray[np.uint8] | None = None


def _vae_file(given: Path) -> Path:
    """The VAE checkpoint a `vae` path names: the file, a run folder's vae/best.safetensors,
    or a folder's best.safetensors (a run's vae/ folder moved away); CheckpointError where
    there is none."""
    for p in (given, given / "vae" / "best.safetensors", given / "best.safetensors"):
        if p.is_file():
            return p
    inside = " (no vae/best.safetensors or best.safetensors in it)" if given.is_dir() else ""
    raise CheckpointError(
        f"VAE {given} does not exist{inside}; pass a VAE checkpoint, or a run folder that "
        "holds vae/best.safetensors"
    )


def _find_vae(ck: Checkpoint, vae: str | Path | Sequence[str | Path] | None) -> Checkpoint | None:
    """The VAE a diffusion checkpoint was trained with: `vae` if given (one that must be it,
    or a sequence of candidates, the first whose weights match), else the run's."""
    want = ck.extra.get("vae_sha256")
    strict = isinstance(vae, (str, Path))
    given: list[str | Path] = [vae] if isinstance(vae, (str, Path)) else list(vae or [])
    places = [_vae_file(Path(v)) for v in given]
    if not ck.config.use_panorama:
        return None
    places += [ck.path.parent.parent / "vae" / "best.safetensors"]
    if ck.extra.get("run"):
        places.append(Path(ck.extra["run"]) / "vae" / "best.safetensors")
    if ck.extra.get("vae_path"):  # a run trained with --vae: the VAE it was given
        places.append(Path(ck.extra["vae_path"]))
    places = list(dict.fromkeys(places))
    for p in places:
        if not p.exists():
            continue  # the run's own places: looked in where they exist
        v = load_checkpoint(p, kind="vae")
        if want is None or v.weights_sha256 == want:
            return v
        if strict:
            raise CheckpointError(
                f"VAE {p} is not the one checkpoint {ck.path} was trained with (weights "
                f"{v.weights_sha256[:12]}, wanted {str(want)[:12]}); pass that run's VAE"
            )
    raise CheckpointError(
        f"checkpoint {ck.path} needs the VAE it was trained with (weights "
        f"{str(want)[:12]}), found in none of {', '.join(map(str, places))}; pass that "
        "VAE: egonav-eval --vae PATH, Predictor.from_checkpoint(..., vae=PATH)"
    )


def _check_options(n_samples: object, guidance_scale: object) -> None:
    if isinstance(n_samples, bool) or not isinstance(n_samples, int | np.integer) or n_samples < 1:
        raise ConfigError(f"n_samples must be a whole number, 1 or more, got {n_samples!r}")
    if guidance_scale is not None and (
        isinstance(guidance_scale, bool)
        or not isinstance(guidance_scale, int | float | np.floating | np.integer)
        or not np.isfinite(guidance_scale)
    ):
        raise ConfigError(
            f"guidance_scale must be a finite number (1: no guidance), got {guidance_scale!r}"
        )


class Predictor:
    """A trained trajectory model (EMA weights) with its VAE and normalisers: the diffusion
    model, an ablation or a baseline (`cv`, `lstm`, `cxa`), all behind one `predict`."""

    def __init__(
        self,
        model: Any,
        normalizers: dict[str, Normalizer],
        vae: PanoramaVAE | None,
        device: torch.device,
    ) -> None:
        self.model = model.eval()
        self.config: ModelConfig = model.config
        self.samplers: tuple[str, ...] = tuple(model.samplers)
        """The sampler names `predict` accepts, the default first."""
        self.normalizers = normalizers
        self.vae = vae.eval() if vae is not None else None
        self.device = device

    @classmethod
    def from_checkpoint(
        cls,
        path: str | Path,
        *,
        device: str | torch.device = "cpu",
        vae: str | Path | Sequence[str | Path] | None = None,
        ema: bool = True,
    ) -> Predictor:
        """A run folder (its model/best.safetensors) or a checkpoint file. The VAE comes from
        `vae` where given (a checkpoint or run folder that must hold it; or a list of them to
        look in, the first whose weights the model names), else from the model's run; weights
        load without running pickled code."""
        p = Path(path)
        if p.is_dir():
            p = p / "model" / "best.safetensors"
        ck = load_checkpoint(p)
        if ck.kind not in FAMILIES or ck.kind != ck.config.family:
            raise CheckpointError(
                f"checkpoint {p} holds a {ck.kind!r} model, not a trajectory model (one of "
                f"{', '.join(FAMILIES)}); pass a run folder or its model/*.safetensors"
            )
        from .train import resolve_device  # `auto`, and a clear line for a bad name

        dev = resolve_device(device) if isinstance(device, str) else torch.device(device)
        model = build_model(ck.config)
        weights = ck.ema if (ema and ck.ema is not None) else ck.model
        load_into(model, weights, f"{ck.kind} weights")
        if (
            "state" not in ck.normalizers
            or (ck.config.use_panorama and "latent" not in ck.normalizers)
            or (ck.config.denoises_offsets and "future" not in ck.normalizers)
        ):
            raise CheckpointError(
                f"checkpoint {p} has no normalisers; it was not made by egonav-train"
            )
        vae_model = None
        vae_ck = _find_vae(ck, vae)
        if vae_ck is not None:
            vae_model = PanoramaVAE(vae_ck.config)
            load_into(vae_model, vae_ck.model, "VAE weights")
            vae_model = vae_model.to(dev)
        return cls(model.to(dev), dict(ck.normalizers), vae_model, dev)

    # ----------------------------------------------------------------------- predicting
    def _check(
        self,
        past_position_m: NDArray[np.float64],
        past_orientation_xyzw: NDArray[np.float64],
        panorama: NDArray[np.uint8] | None,
        batch: bool = True,
    ) -> None:
        p = self.config.past_steps
        want = ("(B, {p}, 3) and (B, {p}, 4)" if batch else "({p}, 3) and ({p}, 4)").format(p=p)
        dims = 3 if batch else 2
        if (
            past_position_m.ndim != dims
            or past_orientation_xyzw.ndim != dims
            or past_position_m.shape[-2:] != (p, 3)
            or past_orientation_xyzw.shape[-2:] != (p, 4)
            or past_position_m.shape[:-2] != past_orientation_xyzw.shape[:-2]
        ):
            other = "; several windows go to predict_batch" if not batch else ""
            raise ShapeError(
                f"past_position_m {past_position_m.shape} and past_orientation_xyzw "
                f"{past_orientation_xyzw.shape} must be {want}: the last "
                f"{p / self.config.rate_hz:g} s at {self.config.rate_hz:g} Hz{other}"
            )
        if not (np.isfinite(past_position_m).all() and np.isfinite(past_orientation_xyzw).all()):
            raise ShapeError("the past poses hold NaN or inf; give finite poses")
        norms = np.linalg.norm(past_orientation_xyzw, axis=-1)
        if (norms < 1e-6).any():
            raise ShapeError(
                "past_orientation_xyzw holds a zero quaternion (no rotation has norm 0); give "
                "unit quaternions x, y, z, w"
            )
        if self.config.use_panorama:
            if panorama is None:
                raise ShapeError(
                    f"this model ({self.config.variant}) needs the panorama at t: "
                    "(5, 180, 360) uint8"
                )
            shape = (len(past_position_m), 5, 180, 360) if batch else (5, 180, 360)
            if panorama.shape != shape or panorama.dtype != np.uint8:
                raise ShapeError(
                    f"panorama has shape {panorama.shape} and dtype {panorama.dtype}; it must be "
                    f"{shape} uint8 (R, G, B, D, S{', one a window' if batch else ''})"
                )

    def predict(
        self,
        past_position_m: NDArray[np.float64],
        past_orientation_xyzw: NDArray[np.float64],
        panorama: NDArray[np.uint8] | None = None,
        n_samples: int = 15,
        sampler: str | None = None,
        *,
        steps: int | None = None,
        ddpm_steps: int | None = None,
        guidance_scale: float | None = None,
        guidance_from_t: int | None = None,
        decode_panoramas: bool = False,
        seed: int | None = None,
    ) -> Prediction:
        """`n_samples` futures of one window: past poses (P, 3), (P, 4) xyzw in W, oldest
        first, at the model's rate; the panorama at the last past pose."""
        pos = np.asarray(past_position_m, np.float64)
        quat = np.asarray(past_orientation_xyzw, np.float64)
        pano = None if panorama is None else np.asarray(panorama)
        self._check(pos, quat, pano, batch=False)  # with the shapes of one window
        return self.predict_batch(
            pos[None], quat[None], None if pano is None else pano[None], n_samples, sampler,
            steps=steps, ddpm_steps=ddpm_steps, guidance_scale=guidance_scale,
            guidance_from_t=guidance_from_t, decode_panoramas=decode_panoramas, seed=seed,
        )[0]  # fmt: skip

    @torch.inference_mode()
    def predict_batch(
        self,
        past_position_m: NDArray[np.float64],
        past_orientation_xyzw: NDArray[np.float64],
        panorama: NDArray[np.uint8] | None = None,
        n_samples: int = 15,
        sampler: str | None = None,
        *,
        steps: int | None = None,
        ddpm_steps: int | None = None,
        guidance_scale: float | None = None,
        guidance_from_t: int | None = None,
        decode_panoramas: bool = False,
        seed: int | None = None,
    ) -> list[Prediction]:
        """Several windows at once: (B, P, 3), (B, P, 4), panoramas (B, 5, 180, 360)."""
        pos = np.asarray(past_position_m, np.float64)
        quat = np.asarray(past_orientation_xyzw, np.float64)
        panorama = None if panorama is None else np.asarray(panorama)
        self._check(pos, quat, panorama)  # the options: sample_ego checks them
        rot = Rotation.from_quat(quat.reshape(-1, 4)).as_matrix().reshape(*quat.shape[:-1], 3, 3)
        past = ego_states_batch(pos, rot, pos[:, -1], rot[:, -1])
        states, latents = self.sample_ego(
            past, panorama, n_samples, sampler, seed=seed, steps=steps, ddpm_steps=ddpm_steps,
            guidance_scale=guidance_scale, guidance_from_t=guidance_from_t,
        )  # fmt: skip
        out = []
        for b in range(len(pos)):
            t_we = ego_frame(pos[b, -1], quat[b, -1])
            out.append(self._to_world(states[b], t_we, None if latents is None else latents[b]))
        if decode_panoramas and latents is not None and self.vae is not None:
            out = [self._decode(p) for p in out]
        return out

    @torch.inference_mode()
    def sample_ego(
        self,
        past_states: NDArray[np.floating],
        panorama: NDArray[np.uint8] | None = None,
        n_samples: int = 15,
        sampler: str | None = None,
        *,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        steps: int | None = None,
        ddpm_steps: int | None = None,
        guidance_scale: float | None = None,
        guidance_from_t: int | None = None,
    ) -> tuple[NDArray[np.float64], NDArray[np.float32] | None]:
        """Futures in the ego frame from past ego states, as the evaluation draws them.

        past_states (B, P, 9) in E of their last state (`Windows` items' `past`), panoramas
        (B, 5, 180, 360) at t -> states (B, n, F, 9) in the same E and the predicted future
        latents (B, n, F, L) (None for models that predict none).
        """
        _check_options(n_samples, guidance_scale)
        if past_states.ndim != 3 or past_states.shape[1:] != (self.config.past_steps, 9):
            raise ShapeError(
                f"past_states has shape {past_states.shape}, the model expects (B, "
                f"{self.config.past_steps}, 9)"
            )
        state = self.normalizers["state"]
        past_t = torch.from_numpy(state.normalize(past_states).astype(np.float32)).to(self.device)
        latent_t = std_t = None
        if self.config.use_panorama:
            if self.vae is None or panorama is None:
                raise ShapeError(
                    f"this model ({self.config.variant}) needs the panoramas at t: (B, 5, 180, "
                    "360) uint8"
                )
            mu, logvar = self.vae.posterior(torch.from_numpy(np.array(panorama)).to(self.device))
            latent_t = self.normalizers["latent"].normalize_tensor(mu.float())
            _, scale = self.normalizers["latent"].tensors(self.device)
            std_t = (0.5 * logvar.float()).exp() / scale
        if generator is None and seed is not None:
            generator = torch.Generator(device="cpu").manual_seed(seed)
        given = (
            ("steps", steps),
            ("ddpm_steps", ddpm_steps),
            ("guidance_scale", guidance_scale),
            ("guidance_from_t", guidance_from_t),
        )
        options = {k: v for k, v in given if v is not None}
        x = self.model.sample(
            past_t, latent_t, n_samples, sampler or self.samplers[0], generator=generator,
            latent_std=std_t, **options,
        ).float().cpu()  # fmt: skip
        s_dim = self.config.state_dim
        states = decode_future(
            x[..., :s_dim].numpy(), past_states[:, None], self.normalizers, self.config
        )  # (B, n, F, 9)
        latents = None
        if self.config.predict_latents:
            latents = (
                self.normalizers["latent"].denormalize(x[..., s_dim:].numpy()).astype(np.float32)
            )
        return states, latents

    def _to_world(
        self,
        states: NDArray[np.float64],
        t_we: NDArray[np.float64],
        latents: NDArray[np.float32] | None,
    ) -> Prediction:
        n, f, _ = states.shape
        r_we = t_we[:3, :3]
        position = states[..., :3] @ r_we.T + t_we[:3, 3]
        r_e = ortho6d_to_rotation(states[..., 3:9].reshape(-1, 6))
        quat = Rotation.from_matrix(r_we @ r_e).as_quat().reshape(n, f, 4)
        return Prediction(position, quat, states, t_we, latents)

    @torch.inference_mode()
    def _decode(self, p: Prediction) -> Prediction:
        assert p.latents is not None and self.vae is not None
        flat = torch.from_numpy(p.latents.reshape(-1, p.latents.shape[-1])).to(self.device)
        panos = torch.cat([self.vae.decode(flat[i : i + 64]) for i in range(0, len(flat), 64)])
        shaped = panos.cpu().numpy().reshape(*p.latents.shape[:2], 5, 180, 360)
        return Prediction(
            p.position_m, p.orientation_xyzw, p.ego_states, p.t_world_ego, p.latents, shaped
        )


class StreamingPredictor:
    """Live poses (any rate, in time order) and panoramas in; a prediction on demand.

    The buffer holds the last `past_steps / rate_hz` seconds (plus a little); `predict(t_ns)`
    resamples the poses onto the model's grid ending at t (the latest pose by default) and
    uses the latest panorama at or before t. A gap longer than `max_gap_s` in the poses
    inside the window, or too short a history, is a ShapeError that says how long to wait.
    `max_gap_s` defaults to ingest's rule: 0.25 s, or 1.5 model steps for a slow model (a
    2.5 Hz model's poses come every 0.4 s). A latest panorama older than
    `max_panorama_age_s` (1 s) is refused too: it shows the scene from elsewhere.
    """

    def __init__(
        self,
        predictor: Predictor,
        max_gap_s: float | None = None,
        max_panorama_age_s: float | None = 1.0,
    ) -> None:
        if max_panorama_age_s is not None and not max_panorama_age_s > 0:
            raise ConfigError(
                f"max_panorama_age_s must be positive (None or inf: no limit), got "
                f"{max_panorama_age_s!r}"
            )
        self.max_panorama_age_ns: int | None = None
        if max_panorama_age_s is not None and math.isfinite(max_panorama_age_s):
            self.max_panorama_age_ns = round(max_panorama_age_s * 1e9)
        self.predictor = predictor
        cfg = predictor.config
        if max_gap_s is None:
            max_gap_s = max(0.25, 1.5 / cfg.rate_hz)
        self.window_ns = round((cfg.past_steps - 1) / cfg.rate_hz * 1e9)
        self.step_ns = 1e9 / cfg.rate_hz
        self.max_gap_ns = round(max_gap_s * 1e9)
        self._poses: deque[tuple[int, NDArray[np.float64], NDArray[np.float64]]] = deque()
        self._panos: deque[tuple[int, NDArray[np.uint8]]] = deque()

    def add_pose(
        self, t_ns: int, position_m: NDArray[np.float64], orientation_xyzw: NDArray[np.float64]
    ) -> None:
        """A body pose T_W_B at t_ns (integer nanoseconds): position (3,) m, orientation (4,)
        xyzw; older than the newest one is refused."""
        pos = np.asarray(position_m, float)
        quat = np.asarray(orientation_xyzw, float)
        if pos.shape != (3,) or quat.shape != (4,):
            raise ShapeError(
                f"a pose is position_m (3,) and orientation_xyzw (4,), got {pos.shape} and "
                f"{quat.shape}"
            )
        if not (np.isfinite(pos).all() and np.isfinite(quat).all()) or np.linalg.norm(quat) < 1e-6:
            raise ShapeError(
                f"pose at {t_ns} ns: position {pos.tolist()} and orientation {quat.tolist()} "
                "must be finite, the orientation a unit quaternion x, y, z, w"
            )
        if self._poses and t_ns <= self._poses[-1][0]:
            raise ShapeError(
                f"pose at {t_ns} ns is not after the previous one ({self._poses[-1][0]} ns); "
                "give poses in time order"
            )
        self._poses.append((int(t_ns), pos, quat))
        keep_from = t_ns - self.window_ns - self.max_gap_ns - round(self.step_ns)
        while len(self._poses) > 2 and self._poses[1][0] <= keep_from:
            self._poses.popleft()

    def add_panorama(self, t_ns: int, panorama: NDArray[np.uint8]) -> None:
        """The visual memory at t_ns, (5, 180, 360) uint8 as build-vm writes it (no other
        dtype is cast: a float image in 0..1 would become black)."""
        pano = np.asarray(panorama)
        if pano.shape != (5, 180, 360) or pano.dtype != np.uint8:
            raise ShapeError(
                f"panorama has shape {pano.shape} and dtype {pano.dtype}; it must be (5, 180, "
                "360) uint8 (R, G, B, D, S), as egonav-build-vm writes it"
            )
        self._panos.append((int(t_ns), pano))
        while len(self._panos) > 2 and self._panos[1][0] <= t_ns - self.window_ns:
            self._panos.popleft()

    def ready(self, t_ns: int | None = None) -> bool:
        try:
            self._window(t_ns)
        except ShapeError:
            return False
        return True

    def _window(
        self, t_ns: int | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.uint8] | None]:
        if len(self._poses) < 2:
            raise ShapeError("fewer than 2 poses so far; add poses first")
        t_end = self._poses[-1][0] if t_ns is None else int(t_ns)
        t_start = t_end - self.window_ns
        times = np.array([p[0] for p in self._poses])
        if t_end > times[-1]:
            raise ShapeError(
                f"t_ns {t_end} is {(t_end - times[-1]) / 1e9:.3g} s after the newest pose "
                f"({times[-1]} ns); predict at or before it (times are integer nanoseconds)"
            )
        if t_end < times[0]:
            raise ShapeError(
                f"t_ns {t_end} is {(times[0] - t_end) / 1e9:.3g} s before the oldest pose kept "
                f"({times[0]} ns; the buffer keeps the last {self.window_ns / 1e9:.2f} s and a "
                "little); predict at a time within it (times are integer nanoseconds)"
            )
        if times[0] > t_start:
            have = (t_end - times[0]) / 1e9
            wait = ""
            if t_ns is None or t_end == times[-1]:  # more poses will fill it
                wait = f": wait {(times[0] - t_start) / 1e9:.2f} s more"
            raise ShapeError(
                f"the poses span {have:.2f} s up to {t_end} ns; a prediction at {t_end} ns "
                f"needs {self.window_ns / 1e9:.2f} s before it{wait} (times are integer "
                "nanoseconds)"
            )
        inside = (times >= t_start - self.max_gap_ns) & (times <= t_end + self.max_gap_ns)
        gaps = np.diff(times[inside])
        if len(gaps) and gaps.max() > self.max_gap_ns:
            last_gap_end = times[inside][1:][gaps > self.max_gap_ns][-1]
            wait = (last_gap_end + self.window_ns - t_end) / 1e9
            raise ShapeError(
                f"the poses have a {gaps.max() / 1e9:.2f} s gap in the last "
                f"{self.window_ns / 1e9:.2f} s (more than {self.max_gap_ns / 1e9:.2f} s); wait "
                f"until the window has no gap ({wait:.2f} s more of poses after it)"
            )
        grid = t_end - np.round(np.arange(self.predictor.config.past_steps)[::-1] * self.step_ns)
        pos = np.stack([p[1] for p in self._poses])
        quat = np.stack([p[2] for p in self._poses])
        position = np.stack([np.interp(grid, times, pos[:, k]) for k in range(3)], axis=1)
        orientation = Slerp(times, Rotation.from_quat(quat))(grid).as_quat()
        pano = None
        if self.predictor.config.use_panorama:
            older = [p for p in self._panos if p[0] <= t_end]
            if not older:
                raise ShapeError(f"no panorama at or before {t_end} ns; add_panorama first")
            age = t_end - older[-1][0]
            if self.max_panorama_age_ns is not None and age > self.max_panorama_age_ns:
                raise ShapeError(
                    f"the latest panorama at or before {t_end} ns is {age / 1e9:.2f} s old (more "
                    f"than max_panorama_age_s = {self.max_panorama_age_ns / 1e9:g} s): it shows "
                    "the scene from elsewhere; add_panorama the current one"
                )
            pano = older[-1][1]
        return position, orientation, pano

    def predict(self, t_ns: int | None = None, **kwargs: object) -> Prediction:
        """Predict at t_ns (default: the latest pose); keyword arguments as Predictor.predict."""
        position, orientation, pano = self._window(t_ns)
        return self.predictor.predict(position, orientation, pano, **kwargs)  # type: ignore[arg-type]
