"""Training: the panorama VAE, its latent cache, then the trajectory model, in one run folder.

    RUN_DIR/
      run.json                 config, model, datasets, seed, the recordings of each split
      vae/last.safetensors     (and best.safetensors, log.csv): unless --vae gave one
      latents/<vae>/...        the VM latent of every frame, per VAE (windows.LatentCache)
      normalizers.json         state and latent statistics of the training split (and of
                               the future's offsets from constant velocity: targets.py)
      model/last.safetensors   (+ its optimiser file), best.safetensors, log.csv
      tb/                      TensorBoard logs
      summary.json             the closing figures

A run is deterministic on the CPU: the batch of step s and every random number it uses are
drawn from (seed, stage, s) alone, so a run killed at any point (SIGKILL included) and started
again from its last checkpoint continues the very same loss curve. The loop is one readable
function (`_fit`) built from named helpers, shared by both stages.

With several processes (`torchrun --nproc_per_node N egonav-train ...`), each rank takes its
slice of every step's batch and gradients are averaged (DDP; gloo on the CPU, NCCL on GPUs);
rank 0 alone writes. Nothing here assumes a GPU.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from egonav_data import DatasetError, DatasetReader, write_json_atomic

from .checkpoint import (
    Checkpoint,
    load_checkpoint,
    load_into,
    load_optimizer_state,
    save_checkpoint,
)
from .config import ModelConfig
from .diffusion import EMA
from .errors import ConfigError, EgonavModelError
from .models import build_model
from .normalize import Normalizer
from .targets import encode_future, future_normalizer
from .vae import PanoramaVAE
from .windows import (
    LatentCache,
    RecordingKey,
    Windows,
    WindowSpec,
    assign_splits,
    augment_states,
    mirror_windows,
    pose_only_recordings,
)

__all__ = ["TrainRequest", "TrainSummary", "resolve_device", "train"]

RUN_FORMAT = "egonav-run"
_VAE_VAL_FRAMES = 64
_VAL_BATCHES = 4


@dataclass(frozen=True)
class TrainRequest:
    """What `egonav-train` asks for. `max_steps` and `vae_steps` default to the config's."""

    datasets: tuple[str, ...]
    run_dir: str
    config: ModelConfig
    max_steps: int | None = None
    vae_steps: int | None = None
    seed: int = 0
    device: str = "auto"
    vae: str | None = None
    force: bool = False
    progress: bool = False
    panorama_cache_mb: int = 4096
    """The VAE stage decodes the training panoramas once into memory when they fit in this
    many MiB (about 0.31 MiB a panorama); otherwise it decodes each batch from the dataset,
    `config.train.num_workers` batches ahead on as many threads. 0: never cache."""
    vae_only: bool = False
    """Stop once the run's VAE is trained (or found finished): another process may then train
    runs on it (`vae=RUN_DIR`) while this run's model is trained by the same request without
    `vae_only`, which resumes after the VAE."""
    latent_cache: str | None = None
    """The folder of the VM latents (`windows.LatentCache`), default `RUN_DIR/latents`: runs
    that share a VAE may share it, so each recording is encoded once (kept per VAE, dataset
    and recording, with the frames they came from, so that no run reads another VAE's or a
    stale recording's). Not part of the run: a run resumed with another folder encodes
    again into it."""

    def __post_init__(self) -> None:
        if isinstance(self.datasets, str | Path):  # one folder, not its letters
            object.__setattr__(self, "datasets", (str(self.datasets),))


@dataclass
class StageSummary:
    steps: int = 0
    resumed_from: int = 0
    last_loss: float = math.nan
    best_val_loss: float = math.nan
    items_per_s: float = 0.0
    seconds: float = 0.0
    checkpoint: str = ""

    @property
    def finished_before(self) -> bool:
        """The stage found its run finished: it resumed at its last step and ran none."""
        return bool(self.resumed_from) and self.resumed_from == self.steps


@dataclass
class TrainSummary:
    run_dir: str
    device: str
    rank: int = 0
    """This process's rank under torchrun (0 alone prints and writes)."""
    windows: dict[str, int] = field(default_factory=dict)
    vae: StageSummary | None = None
    model: StageSummary = field(default_factory=StageSummary)
    """No steps and no checkpoint where the run stopped after its VAE (`vae_only`)."""
    left_out: list[str] = field(default_factory=list)
    """Pose-only recordings (no keyframes) left out of a model that sees the visual memory."""

    def text(self) -> str:
        lines = [
            f"run: {self.run_dir} on {self.device}",
            "windows: " + ", ".join(f"{k} {v}" for k, v in self.windows.items()),
        ]
        if self.left_out:
            lines.append(
                f"left out, pose only (no keyframes, so no visual memory): "
                f"{', '.join(self.left_out)}"
            )
        for name, s in (("vae", self.vae), ("model", self.model)):
            if s is None or not (s.steps or s.checkpoint):  # not run (`vae_only`)
                continue
            if s.steps == 0 and s.checkpoint:  # constant velocity: nothing to fit
                lines.append(f"{name}: nothing to fit, saved -> {s.checkpoint}")
                continue
            best = (
                f"best val {s.best_val_loss:.4g}"
                if math.isfinite(s.best_val_loss)
                else "no validation windows: best is the last"
            )
            if s.finished_before:
                lines.append(f"{name}: {s.steps} steps, finished before ({best}) -> {s.checkpoint}")
                continue
            resumed = f" (resumed at {s.resumed_from})" if s.resumed_from else ""
            lines.append(
                f"{name}: {s.steps} steps{resumed}, loss {s.last_loss:.4g}, {best}, "
                f"{s.items_per_s:.0f} items/s, {s.seconds:.0f} s -> {s.checkpoint}"
            )
        return "\n".join(lines)


# --------------------------------------------------------------------------- devices, ranks
def resolve_device(name: str) -> torch.device:
    """`auto` (CUDA where present, else the CPU), `cpu`, `cuda`, `cuda:N`."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device {name!r}; use auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device {name!r} asked for, but this machine has no CUDA GPU; use cpu")
    return dev


@dataclass(frozen=True)
class _Ranks:
    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        return self.rank == 0


def _ranks(device: torch.device) -> _Ranks:
    """This process's rank under torchrun (WORLD_SIZE > 1), with the process group made."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return _Ranks()
    import torch.distributed as dist

    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return _Ranks(dist.get_rank(), dist.get_world_size())


def _step_seed(seed: int, stage: str, step: int) -> int:
    """The seed of one step: a function of (seed, stage, step) alone."""
    return int(np.random.SeedSequence([seed, sum(map(ord, stage)), step]).generate_state(1)[0])


# --------------------------------------------------------------------------- the run folder
def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        return dict(json.loads(path.read_text()))
    except FileNotFoundError:
        return None
    except (OSError, ValueError):
        raise EgonavModelError(f"{path} is unreadable; remove the run folder or fix it") from None


def _run_record(req: TrainRequest, splits: dict[str, list[RecordingKey]]) -> dict[str, Any]:
    return {
        "format": RUN_FORMAT,
        "config": req.config.to_dict(),
        "config_hash": req.config.hash(),
        "model": req.config.variant,
        "datasets": [str(Path(d).resolve()) for d in req.datasets],
        "seed": req.seed,
        "vae": str(Path(req.vae).resolve()) if req.vae else None,
        "splits": {s: [[k.dataset, k.recording_id] for k in keys] for s, keys in splits.items()},
    }


def _check_run_folder(run: Path, record: dict[str, Any], force: bool) -> bool:
    """Whether the run folder holds this run (to resume); refuses another run or folder."""
    old = _read_json(run / "run.json")
    if old is None:
        if run.exists() and any(run.iterdir()):
            raise ConfigError(
                f"{run} is not empty and holds no run (no run.json); give a new folder"
            )
        return False
    if force:
        shutil.rmtree(run)
        return False
    if old.get("format") != RUN_FORMAT:
        raise ConfigError(f"{run}/run.json is not an egonav run; give a new folder")
    for key in ("datasets", "seed", "model", "vae", "splits"):
        if old.get(key) != record[key]:
            raise ConfigError(
                f"{run} holds a run with another {key} ({json.dumps(old.get(key))[:120]} != "
                f"{json.dumps(record[key])[:120]}); use --force to start over, or another folder"
            )
    diff = ModelConfig.from_dict(old["config"]).diff(ModelConfig.from_dict(record["config"]))
    if diff:
        more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
        raise ConfigError(
            f"{run} holds a run with another config: {diff[0]} (run != asked){more}; use "
            "--force to start over, or another folder"
        )
    return True


# --------------------------------------------------------------------------- logs
class _Log:
    """A stage's CSV log (and TensorBoard), cut back to the checkpoint's step on resume."""

    def __init__(self, folder: Path, stage: str, resume_step: int, enabled: bool) -> None:
        self.path = folder / "log.csv"
        self.enabled = enabled
        self.stage = stage
        self.tb: Any = None
        if not enabled:
            return
        folder.mkdir(parents=True, exist_ok=True)
        rows: list[dict[str, str]] = []
        if self.path.exists():
            with self.path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= resume_step]
        self.fields = ["step", "loss", "lr", "items_per_s", "val_loss"]
        with self.path.open("w", newline="") as f:
            w = csv.DictWriter(f, self.fields)
            w.writeheader()
            w.writerows(rows)
        try:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(str(folder.parent / "tb" / stage), purge_step=resume_step + 1)
        except ImportError:  # tensorboard is optional at run time
            self.tb = None

    def write(self, step: int, **values: float) -> None:
        if not self.enabled:
            return
        with self.path.open("a", newline="") as f:
            row = {"step": step} | {k: f"{v:.6g}" for k, v in values.items()}
            csv.DictWriter(f, self.fields).writerow(row)
        if self.tb is not None:
            for k, v in values.items():
                self.tb.add_scalar(f"{self.stage}/{k}", v, step)

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def read_log(path: str | Path) -> list[dict[str, float]]:
    """A stage's log.csv as rows of floats (empty cells: NaN)."""
    with Path(path).open() as f:
        return [{k: float(v) if v else math.nan for k, v in r.items()} for r in csv.DictReader(f)]


# --------------------------------------------------------------------------- one stage
class _VaeLoss(nn.Module):
    """The VAE's loss as a module's forward, so that DDP sees the forward it averages: this
    rank's slice of the whole batch's draws, and the MMD over every rank's latents (so that
    N ranks give the one-process gradient of the same batch, as `_ModelLoss`)."""

    def __init__(self, vae: PanoramaVAE, ranks: _Ranks | None = None) -> None:
        super().__init__()
        self.vae = vae
        self.ranks = ranks or _Ranks()

    def forward(
        self, panoramas: Tensor, noise: Tensor | None = None, prior: Tensor | None = None
    ) -> Tensor:
        """panoramas: (b, 5, 180, 360) uint8, this rank's; noise (b, L), its part of the
        batch's reparameterisation draws; prior (B, L), the whole batch's -> the loss ()."""
        gather = _gather_over_ranks if self.ranks.world > 1 else None
        return self.vae.loss(panoramas, noise, prior, gather).total


def _gather_over_ranks(z: Tensor) -> Tensor:
    """Every rank's z, concatenated (an MMD does not depend on the order), with the gradient
    of this rank's own part (torch.distributed.nn's all_gather)."""
    from torch.distributed.nn.functional import all_gather

    return torch.cat(list(all_gather(z)), dim=0)


class _ModelLoss(nn.Module):
    """A trajectory model's loss as a module's forward, on this rank's slice of the whole
    batch's draws: with N ranks the averaged gradient is the one-process gradient of the same
    batch."""

    def __init__(self, model: Any) -> None:
        super().__init__()
        self.model = model

    def forward(
        self,
        target: Tensor,
        past: Tensor,
        latent: Tensor | None,
        draws: tuple[Tensor, ...],
    ) -> Tensor:
        """target (b, F, C), past (b, P, 9), latent (b, L) or None; draws: the model's random
        numbers of these b windows (TrajectoryModel.draw) -> the loss ()."""
        loss: Tensor = self.model.loss(target, past, latent, draws=draws)
        return loss


def _draws(
    model: Any,
    batch: int,
    gen: torch.Generator,
    ranks: _Ranks,
    device: torch.device,
    progress: float,
) -> tuple[Tensor, ...]:
    """The draws of a whole batch (from `gen`, on the CPU), this rank's part on `device`."""
    part = slice(ranks.rank, None, ranks.world)
    drawn = model.draw(batch, gen, torch.device("cpu"), progress)
    return tuple(d[part].to(device) for d in drawn)


@dataclass
class _Stage:
    """What `_fit` needs of a stage: its module, the loss of a step's batch, the validation
    loss, how often to validate and save, and how to save."""

    name: str
    folder: Path
    module: nn.Module
    """The model that is saved (and averaged by the EMA)."""
    loss_module: nn.Module
    """A module holding `module` whose forward is a batch's loss (what DDP wraps)."""
    lr: float
    weight_decay: float
    warmup_steps: int
    max_steps: int
    grad_clip_norm: float
    ema_decay: float | None
    batch_loss: Callable[[nn.Module, int, torch.Generator], Tensor]
    val_loss: Callable[[nn.Module], float] | None
    val_every: int
    checkpoint_every: int
    save: Callable[[Path, nn.Module, EMA | None, int, dict[str, Any] | None, dict[str, Any]], Path]
    items_per_step: int


def _lr_at(step: int, stage: _Stage) -> float:
    """Linear warm-up, then a cosine decay to a tenth of the rate at max_steps."""
    if step < stage.warmup_steps:
        return stage.lr * (step + 1) / stage.warmup_steps
    span = max(1, stage.max_steps - stage.warmup_steps)
    frac = min(1.0, (step - stage.warmup_steps) / span)
    return stage.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))


def _resume(stage: _Stage, ema: EMA | None, opt: torch.optim.Optimizer) -> tuple[int, float]:
    """Load the stage's last checkpoint if there is one: (its step, its best val loss)."""
    last = stage.folder / "last.safetensors"
    if not last.exists():
        return 0, math.inf
    ck = load_checkpoint(last)
    load_into(stage.module, ck.model)
    if ema is not None and ck.ema is not None:
        ema.load_state_dict(ck.ema, ck.ema_updates)
    opt.load_state_dict(load_optimizer_state(ck))
    best = ck.extra.get("best_val_loss")  # None: saved before any validation loss
    return ck.step, math.inf if best is None else float(best)


def _fit(
    stage: _Stage, ranks: _Ranks, device: torch.device, progress: bool, seed: int
) -> StageSummary:
    """The training loop of one stage: step, log, validate, save; resumable."""
    from tqdm import tqdm

    loss_module = stage.loss_module.to(device)
    module = stage.module
    ema = EMA(module, stage.ema_decay) if stage.ema_decay is not None else None
    # foreach: one kernel a step for all tensors (on the CPU too, where it is not the
    # default), the same numbers at half the time of a tensor at a time
    opt = torch.optim.AdamW(
        module.parameters(), lr=stage.lr, weight_decay=stage.weight_decay, foreach=True
    )
    start, best = _resume(stage, ema, opt)
    if ema is not None:
        ema.module.to(device)
    train_module: nn.Module = loss_module
    if ranks.world > 1:
        train_module = nn.parallel.DistributedDataParallel(
            loss_module, device_ids=[device.index] if device.type == "cuda" else None
        )
    log = _Log(stage.folder, stage.name, start, ranks.main)
    summary = StageSummary(resumed_from=start, best_val_loss=best)
    t0 = time.perf_counter()
    bar = tqdm(
        total=stage.max_steps,
        initial=start,
        desc=stage.name,
        unit="step",
        disable=not (progress and ranks.main),
    )
    loss_v, rate = math.nan, 0.0
    for step in range(start, stage.max_steps):
        tick = time.perf_counter()
        lr = _lr_at(step, stage)
        for group in opt.param_groups:
            group["lr"] = lr
        torch.manual_seed(_step_seed(seed, stage.name, step))
        gen = torch.Generator(device="cpu").manual_seed(_step_seed(seed, stage.name + "/g", step))
        module.train()
        loss = stage.batch_loss(train_module, step, gen)
        if not torch.isfinite(loss):
            raise EgonavModelError(
                f"{stage.name}: the loss is {loss.item()} at step {step}; lower the learning "
                f"rate ({stage.lr:g}) or check the data"
            )
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(module.parameters(), stage.grad_clip_norm)
        opt.step()
        if ema is not None:
            ema.update(module)
        loss_v = _mean_over_ranks(loss.detach(), ranks)
        rate = stage.items_per_step / max(time.perf_counter() - tick, 1e-9)
        done = step + 1
        val = math.nan
        if stage.val_loss is not None and (done % stage.val_every == 0 or done == stage.max_steps):
            val = stage.val_loss(ema.module if ema is not None else module)
        log.write(done, loss=loss_v, lr=lr, items_per_s=rate, val_loss=val)
        bar.set_postfix(loss=f"{loss_v:.4f}", per_s=f"{rate:.0f}", refresh=False)
        bar.update(1)
        if ranks.main:
            if not math.isnan(val) and val < best:
                best = val
                stage.save(stage.folder / "best.safetensors", module, ema, done, None, {})
            if done % stage.checkpoint_every == 0 or done == stage.max_steps:
                extra = {"best_val_loss": best if math.isfinite(best) else None}
                stage.save(
                    stage.folder / "last.safetensors", module, ema, done, opt.state_dict(), extra
                )
    bar.close()
    log.close()
    last = stage.folder / "last.safetensors"
    if ranks.main and stage.val_loss is None and last.exists():  # no validation: last is best
        shutil.copyfile(last, stage.folder / "best.safetensors")
    summary.steps = stage.max_steps
    summary.last_loss = loss_v
    summary.best_val_loss = best if math.isfinite(best) else math.nan
    summary.items_per_s = rate
    summary.seconds = time.perf_counter() - t0
    summary.checkpoint = str(stage.folder / "best.safetensors")
    return summary


# --------------------------------------------------------------------------- the VAE stage
def _panoramas_at(windows: Windows, flat: NDArray[np.int64]) -> NDArray[np.uint8]:
    """(K, 5, 180, 360) panoramas of frames numbered across the windows' recordings in turn
    (every frame of each, windows or not), read a recording at a time."""
    ends = np.cumsum([len(r.position_m) for r in windows.recordings])
    rec = np.searchsorted(ends, flat, side="right")
    frame = flat - np.concatenate([[0], ends])[rec]
    out = np.empty((len(flat), 5, 180, 360), np.uint8)
    for r in np.unique(rec):
        sel = np.flatnonzero(rec == r)
        w = windows.recordings[int(r)]
        out[sel] = w.reader.panoramas(w.key.recording_id, frame[sel])
    return out


def _frame_count(windows: Windows) -> int:
    return sum(len(r.position_m) for r in windows.recordings)


class _PanoramaBatches:
    """Panorama batches drawn from (seed, step) alone. The training panoramas are decoded
    once into memory when they fit in `cache_mb` (one sequential pass, a row group at a time);
    otherwise each batch is decoded from the dataset, `ahead` batches prefetched on as many
    threads (Parquet decoding releases the GIL). Either way a step sees the same panoramas."""

    def __init__(
        self, windows: Windows, batch: int, seed: int, ranks: _Ranks, cache_mb: int, ahead: int
    ) -> None:
        self.windows = windows
        self.total = _frame_count(windows)
        self.batch, self.seed, self.ranks = batch, seed, ranks
        self.cache: NDArray[np.uint8] | None = None
        if 0 < self.total * PANORAMA_BYTES <= cache_mb * 2**20:
            self.cache = _decode_all(windows, self.total)
        self.ahead_n = max(0, ahead) if self.cache is None else 0
        self.pool = ThreadPoolExecutor(max(1, self.ahead_n))
        self.ahead: dict[int, Future[NDArray[np.uint8]]] = {}

    def _pick(self, step: int) -> NDArray[np.int64]:
        rng = np.random.default_rng(_step_seed(self.seed, "vae/data", step))
        pick = rng.integers(0, self.total, self.batch)
        return pick[self.ranks.rank :: self.ranks.world]

    def _make(self, step: int) -> NDArray[np.uint8]:
        if self.cache is not None:
            return self.cache[self._pick(step)]
        return _panoramas_at(self.windows, self._pick(step))

    def get(self, step: int) -> NDArray[np.uint8]:
        fut = self.ahead.pop(step, None)
        data = fut.result() if fut is not None else self._make(step)
        for k in range(step + 1, step + 1 + self.ahead_n):
            if k not in self.ahead:
                self.ahead[k] = self.pool.submit(self._make, k)
        return data

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


PANORAMA_BYTES = 5 * 180 * 360
"""Bytes of one decoded panorama."""


def _decode_all(windows: Windows, total: int) -> NDArray[np.uint8]:
    """(total, 5, 180, 360): every frame's panorama of the windows' recordings in turn (the
    numbering of `_panoramas_at`), read in storage order."""
    out = np.empty((total, 5, 180, 360), np.uint8)
    start = 0
    for w in windows.recordings:
        n = len(w.position_m)
        for _, fi, panos in w.reader.iter_panoramas([w.key.recording_id]):
            out[start + fi] = panos
        start += n
    return out


def _vae_val_panoramas(windows: Windows | None) -> NDArray[np.uint8] | None:
    """Up to _VAE_VAL_FRAMES panoramas spread evenly over the validation recordings."""
    if windows is None or not windows.recordings:
        return None
    total = _frame_count(windows)
    pick = np.unique(np.linspace(0, total - 1, min(total, _VAE_VAL_FRAMES)).round()).astype(int)
    return _panoramas_at(windows, pick)


def _train_vae(
    req: TrainRequest,
    run: Path,
    train_w: Windows,
    val_w: Windows | None,
    device: torch.device,
    ranks: _Ranks,
) -> tuple[Checkpoint, StageSummary | None]:
    cfg = req.config
    folder = run / "vae"
    torch.manual_seed(_step_seed(req.seed, "vae/init", 0))
    vae = PanoramaVAE(cfg)
    steps = req.vae_steps if req.vae_steps is not None else cfg.vae.max_steps
    batches = _PanoramaBatches(
        train_w,
        cfg.vae.batch_size,
        req.seed,
        ranks,
        req.panorama_cache_mb,
        cfg.train.num_workers,
    )
    val_panos = _vae_val_panoramas(val_w)

    def batch_loss(m: nn.Module, step: int, gen: torch.Generator) -> Tensor:
        # the whole batch's draws from the step's generator, this rank's part of the noise
        shape = (cfg.vae.batch_size, cfg.latent_dim)
        noise = torch.randn(shape, generator=gen)[ranks.rank :: ranks.world].to(device)
        prior = torch.randn(shape, generator=gen).to(device)
        return m(torch.from_numpy(batches.get(step)).to(device), noise, prior)

    @torch.no_grad()
    def val_loss(m: nn.Module) -> float:
        assert val_panos is not None
        m.eval()
        torch.manual_seed(req.seed)
        losses = [
            float(m.loss(torch.from_numpy(val_panos[i : i + 8]).to(device)).total)  # type: ignore[operator]
            for i in range(0, len(val_panos), 8)
            if len(val_panos[i : i + 8]) >= 2
        ]
        return float(np.mean(losses)) if losses else math.nan

    def save(path: Path, m: nn.Module, ema: EMA | None, step: int, opt: Any, extra: Any) -> Path:
        return save_checkpoint(
            path,
            kind="vae",
            config=cfg,
            model=m.state_dict(),
            step=step,
            optimizer=opt,
            extra=extra,
        )

    stage = _Stage(
        "vae",
        folder,
        vae,
        _VaeLoss(vae, ranks),
        cfg.vae.lr,
        0.0,
        0,
        steps,
        1.0,
        None,
        batch_loss,
        val_loss if val_panos is not None and len(val_panos) >= 2 else None,
        max(1, min(cfg.train.val_every, steps)),
        max(1, min(cfg.train.checkpoint_every, steps)),
        save,
        cfg.vae.batch_size,
    )
    try:
        summary = _fit(stage, ranks, device, req.progress, req.seed)
    finally:
        batches.close()
    _barrier(ranks)
    return load_checkpoint(folder / "best.safetensors", kind="vae"), summary


def _given_vae(spec: str, cfg: ModelConfig) -> Checkpoint:
    """The VAE of `--vae`: a checkpoint file, or a run folder (its vae/best.safetensors)."""
    p = Path(spec)
    if p.is_dir():
        p = p / "vae" / "best.safetensors"
    ck = load_checkpoint(p, kind="vae")
    if ck.config.latent_dim != cfg.latent_dim:
        raise ConfigError(
            f"--vae {spec}: its latent has {ck.config.latent_dim} numbers, the config "
            f"{cfg.latent_dim} (latent_dim); train with latent_dim = {ck.config.latent_dim} or "
            "another VAE"
        )
    if ck.config.use_semantics != cfg.use_semantics:
        raise ConfigError(
            f"--vae {spec}: it was trained with use_semantics = "
            f"{str(ck.config.use_semantics).lower()}, the config asks for "
            f"{str(cfg.use_semantics).lower()}; use a VAE of the same inputs"
        )
    return ck


def vae_from_checkpoint(ck: Checkpoint, device: torch.device) -> PanoramaVAE:
    vae = PanoramaVAE(ck.config)
    load_into(vae, ck.model, "VAE weights")
    return vae.to(device).eval()


def _encoder(vae: PanoramaVAE, device: torch.device) -> Callable[[NDArray[np.uint8]], Any]:
    """Panoramas -> their posterior means and standard deviations (the latent cache's)."""

    @torch.inference_mode()
    def encode(panos: NDArray[np.uint8]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        mus, stds = [], []
        for i in range(0, len(panos), 32):
            mu, logvar = vae.posterior(torch.from_numpy(np.array(panos[i : i + 32])).to(device))
            mus.append(mu.float().cpu())
            stds.append((0.5 * logvar.float()).exp().cpu())
        return torch.cat(mus).numpy(), torch.cat(stds).numpy()

    return encode


# --------------------------------------------------------------------------- the model stage
def fit_normalizers(windows: Windows, cfg: ModelConfig) -> dict[str, Normalizer]:
    """State (and latent) statistics over the training windows, past and future together;
    with `diffusion.state_target = cv_offset` also the `future` offsets' own. With
    `train.mirror_augment`, over the windows and their mirror images together, so that a
    mirrored window is in the range its unmirrored twin is (min-max normalisation clips
    outside it)."""
    s = windows.state_sample()
    if cfg.train.mirror_augment:  # half the training windows are mirrored: fit on both
        m = mirror_windows(s)
        s = {k: np.concatenate([s[k], m[k]]) for k in m if k in s}
    # samples are clipped to [-1, 1] (diffusion.clip_sample): the training range must map there
    mode = "minmax" if cfg.diffusion.clip_sample else "standard"
    out = {"state": Normalizer.fit(np.concatenate([s["past"], s["future"]], axis=1), mode)}
    future = future_normalizer(s["future"], s["past"], cfg, mode)
    if future is not None:  # diffusion.state_target = cv_offset
        out["future"] = future
    if "latent" in s:
        lat = np.concatenate([s["latent"][:, None], s["future_latents"]], 1)
        out["latent"] = Normalizer.fit(lat, mode)
    return out


def model_inputs(
    batch: dict[str, NDArray[Any]],
    cfg: ModelConfig,
    norms: dict[str, Normalizer],
    device: torch.device,
) -> tuple[Tensor, Tensor, Tensor | None]:
    """(target (B, F, C), past (B, P, 9), latent (B, L) or None), normalised, on `device`."""
    state, lat = norms["state"], norms.get("latent")

    def t(x: NDArray[Any]) -> Tensor:
        return torch.from_numpy(np.ascontiguousarray(x, np.float32)).to(device)

    past = t(state.normalize(batch["past"]))
    target = t(encode_future(batch["future"], batch["past"], norms, cfg))
    latent = None
    if cfg.use_panorama:
        assert lat is not None
        latent = t(lat.normalize(batch["latent"]))
        if cfg.predict_latents:
            target = torch.cat([target, t(lat.normalize(batch["future_latents"]))], dim=-1)
    return target, past, latent


def _train_model(
    req: TrainRequest,
    run: Path,
    train_w: Windows,
    val_w: Windows | None,
    norms: dict[str, Normalizer],
    vae_sha: str | None,
    device: torch.device,
    ranks: _Ranks,
    vae_path: str | None = None,
) -> StageSummary:
    cfg = req.config
    torch.manual_seed(_step_seed(req.seed, "model/init", 0))
    model = build_model(cfg)
    steps = req.max_steps if req.max_steps is not None else cfg.train.max_steps
    if not model.trainable:  # nothing to fit (constant velocity): one checkpoint at step 0
        steps = 0
    b = cfg.train.batch_size

    def batch_loss(m: nn.Module, step: int, gen: torch.Generator) -> Tensor:
        rng = np.random.default_rng(_step_seed(req.seed, "model/data", step))
        idx = rng.integers(0, len(train_w), b)[ranks.rank :: ranks.world]
        batch = train_w.batch(idx)
        if cfg.train.augments:
            batch = augment_states(batch, cfg.train.scale_augment, cfg.train.mirror_augment, rng)
        target, past, latent = model_inputs(batch, cfg, norms, device)
        return m(target, past, latent, _draws(model, b, gen, ranks, device, step / max(1, steps)))

    val_batches = None
    if val_w is not None and len(val_w):
        rng = np.random.default_rng(req.seed)
        picks = rng.choice(len(val_w), min(len(val_w), _VAL_BATCHES * b), replace=False)
        val_batches = [val_w.batch(np.sort(picks[i : i + b])) for i in range(0, len(picks), b)]

    @torch.no_grad()
    def val_loss(m: Any) -> float:
        assert val_batches is not None
        m.eval()
        gen = torch.Generator().manual_seed(req.seed)
        return float(
            np.mean(
                [
                    m.loss(*model_inputs(vb, cfg, norms, device), generator=gen).item()
                    for vb in val_batches
                ]
            )
        )

    def save(path: Path, m: nn.Module, ema: EMA | None, step: int, opt: Any, extra: Any) -> Path:
        return save_checkpoint(
            path,
            kind=cfg.family,
            config=cfg,
            model=m.state_dict(),
            ema=ema.state_dict() if ema is not None else None,
            ema_updates=ema.updates if ema is not None else 0,
            normalizers=norms,
            step=step,
            optimizer=opt,
            extra=dict(extra)
            | {"vae_sha256": vae_sha, "vae_path": vae_path, "run": str(run.resolve())},
        )

    stage = _Stage(
        "model",
        run / "model",
        model,
        _ModelLoss(model),
        cfg.train.lr,
        cfg.train.weight_decay,
        cfg.train.warmup_steps,
        steps,
        cfg.train.grad_clip_norm,
        cfg.train.ema_decay,
        batch_loss,
        val_loss if val_batches else None,
        max(1, min(cfg.train.val_every, steps)),
        max(1, min(cfg.train.checkpoint_every, steps)),
        save,
        b,
    )
    if not model.trainable:
        return _save_untrained(stage, model, ranks)
    return _fit(stage, ranks, device, req.progress, req.seed)


def _save_untrained(stage: _Stage, model: nn.Module, ranks: _Ranks) -> StageSummary:
    """A model without weights to fit (constant velocity): its checkpoint at step 0, as last
    and best, so that the predictor and the evaluation load it as any other run."""
    if ranks.main:
        stage.folder.mkdir(parents=True, exist_ok=True)
        for name in ("last", "best"):
            stage.save(stage.folder / f"{name}.safetensors", model, None, 0, None, {})
    return StageSummary(checkpoint=str(stage.folder / "best.safetensors"))


def _mean_over_ranks(x: Tensor, ranks: _Ranks) -> float:
    if ranks.world > 1:
        import torch.distributed as dist

        x = x.clone()
        dist.all_reduce(x)
        x /= ranks.world
    return float(x.item())


def _barrier(ranks: _Ranks) -> None:
    if ranks.world > 1:
        import torch.distributed as dist

        dist.barrier()


# --------------------------------------------------------------------------- the whole run
def _refuse_vae_past_model(run: Path, vae_steps: int) -> None:
    """A resumed run whose trajectory model has begun stands on its VAE's weights (its latent
    cache and its checkpoints name them): training that VAE further would replace them."""
    vae_last = run / "vae" / "last.safetensors"
    if not (run / "model" / "last.safetensors").exists() or not vae_last.exists():
        return
    done = load_checkpoint(vae_last, kind="vae").step
    if vae_steps > done:
        raise ConfigError(
            f"{run}: its model was trained on the VAE of {done} steps, and --vae-steps "
            f"{vae_steps} would train that VAE on, leaving the model without the weights it "
            f"was trained on; keep --vae-steps {done}, train a new run (another -o) with "
            f"--vae-steps {vae_steps}, or pass --force to start this run over"
        )


def _splits(readers: Sequence[DatasetReader], seed: int) -> dict[str, list[RecordingKey]]:
    by = assign_splits(readers, seed)
    return {s: sorted(k for k, v in by.items() if v == s) for s in ("train", "val", "test")}


def train(req: TrainRequest) -> TrainSummary:
    """Train a run: check the data and the run folder (nothing is written before both pass),
    then the VAE (unless given), the latent cache, the normalisers and the trajectory model."""
    cfg = req.config
    if not req.datasets:
        raise ConfigError("no dataset given; pass one or more dataset folders")
    for steps, name in ((req.max_steps, "--max-steps"), (req.vae_steps, "--vae-steps")):
        if steps is not None and steps < 1:
            raise ConfigError(f"{name} must be at least 1, got {steps}")
    device = resolve_device(req.device)
    ranks = _ranks(device)
    try:
        readers = [DatasetReader(d) for d in req.datasets]
    except DatasetError as exc:
        raise ConfigError(str(exc)) from None
    splits = _splits(readers, req.seed)
    if not splits["train"]:
        raise ConfigError(
            f"no training recordings in {', '.join(req.datasets)} (their markers name other "
            "splits); ingest some with --split train, or leave their split unset"
        )
    spec = WindowSpec.from_config(cfg)
    wants_vm = cfg.use_panorama
    left_out: list[RecordingKey] = []
    if wants_vm:
        left_out = pose_only_recordings(
            readers,
            splits["train"] + splits["val"],
            lambda key: (
                f"recording {key} has no visual memory (vm/); run egonav-build-vm "
                f"{key.dataset} first, or train --model traj_only"
            ),
        )
        splits = {s: [k for k in keys if k not in left_out] for s, keys in splits.items()}
        if not splits["train"]:
            raise ConfigError(
                f"every training recording of {', '.join(req.datasets)} is pose only (no "
                "keyframes), and this model sees the visual memory, made from keyframes; "
                "train --model traj_only, or ingest recordings with colour and depth"
            )
    train_w = Windows(readers, spec, recordings=splits["train"], panoramas=False)
    if req.vae_only and not (wants_vm and not req.vae):
        why = "it is given one (--vae)" if req.vae else "its model sees no visual memory"
        raise ConfigError(f"vae_only: this run trains no VAE, as {why}; drop vae_only")
    vae_ck = _given_vae(req.vae, cfg) if (req.vae and wants_vm) else None
    run = Path(req.run_dir)
    record = _run_record(req, splits)
    resuming = _check_run_folder(run, record, req.force)
    if resuming and wants_vm and vae_ck is None:
        vae_steps = req.vae_steps if req.vae_steps is not None else cfg.vae.max_steps
        _refuse_vae_past_model(run, vae_steps)
    if ranks.main:
        run.mkdir(parents=True, exist_ok=True)
        write_json_atomic(run / "run.json", record)
    _barrier(ranks)
    summary = TrainSummary(str(run), str(device), ranks.rank)
    summary.left_out = [str(k) for k in left_out]
    val_w = Windows(readers, spec, recordings=splits["val"]) if splits["val"] else None
    cache = None
    vae_sha = None
    if wants_vm:
        if vae_ck is None:
            vae_ck, summary.vae = _train_vae(req, run, train_w, val_w, device, ranks)
        if req.vae_only:
            summary.windows = {"train": len(train_w), "val": len(val_w) if val_w is not None else 0}
            return summary
        vae_sha = vae_ck.weights_sha256
        encoder = _encoder(vae_from_checkpoint(vae_ck, device), device)
        folder = Path(req.latent_cache) if req.latent_cache else run / "latents"
        cache = LatentCache(folder, vae_sha, encoder, cfg.latent_dim)
        mirrored = cfg.train.mirror_augment  # the mirrored windows' scene goes with them
        train_w = Windows(
            readers, spec, recordings=splits["train"], latents=cache, mirrored_latents=mirrored
        )
        if splits["val"]:
            val_w = Windows(readers, spec, recordings=splits["val"], latents=cache)
    summary.windows = {"train": len(train_w), "val": len(val_w) if val_w is not None else 0}
    norms = _normalizers(run, train_w, cfg, resuming, ranks)
    vae_path = str(Path(vae_ck.path).resolve()) if vae_ck is not None else None
    summary.model = _train_model(req, run, train_w, val_w, norms, vae_sha, device, ranks, vae_path)
    if ranks.main:
        write_json_atomic(run / "summary.json", _summary_dict(summary))
    return summary


def _normalizers(
    run: Path, windows: Windows, cfg: ModelConfig, resuming: bool, ranks: _Ranks
) -> dict[str, Normalizer]:
    """The run's normalisers: fitted once on the training windows, then read back."""
    path = run / "normalizers.json"
    if resuming and path.exists():
        data = _read_json(path) or {}
        return {k: Normalizer.from_dict(v) for k, v in data.items()}
    norms = fit_normalizers(windows, cfg)
    if ranks.main:
        write_json_atomic(path, {k: v.to_dict() for k, v in norms.items()})
    return norms


def _summary_dict(s: TrainSummary) -> dict[str, Any]:
    from dataclasses import asdict

    return asdict(s)
