"""ETH/UCY, the benchmark every pedestrian predictor reports, as the field runs it
(docs/ethucy.md), through our own dataset, window, training and predictor code.

- Data: the Social-GAN split folders `ROOT/SCENE/{train,val,test}/*.txt` (`frame ped_id x y`,
  metres, a row every 10 video frames = 0.4 s), ingested at their own 2.5 Hz (`INGEST`): every
  frame is an annotation, one track a pedestrian, in the ground plane, the heading from past
  displacements only (egonav_data's ETH/UCY reader).
- Leave one scene out: for each of eth, hotel, univ, zara1, zara2, train on its `train/`,
  select the checkpoint on its `val/` (the lowest validation loss), report on its `test/`.
- Windows: every pedestrian at every step that has 8 past and 12 future annotated steps
  (3.2 s + 4.8 s), in the ego frame of the last past step; nothing else (no scene, no
  neighbours).
- Metrics: best of 20 per agent window: ADE (the least mean displacement over the 20
  samples), FDE as the independent minimum (most papers) and `fde_joint`, the final
  displacement of the best-ADE sample; the mean over windows per scene, then the mean over
  the scenes. Positions in metres as annotated: no rescaling of ETH.
- Models: `cv` (the last past displacement continued), `cv_sampled` (its direction turned by
  N(0, 25 deg), 20 samples: Schoeller et al. 2020), `lstm` (our LSTM-VAE, trajectory only, so
  deterministic) and `diffusion` (the `ethucy` config's trajectory-only model).

`run_ethucy(EthUcyRequest(...))` does all of it, resumably, and writes

    OUT/
      data/SCENE/             the scene's dataset (train, val and test recordings at 2.5 Hz)
      runs/SCENE/MODEL/       one training run a scene and model (cv: its step-0 checkpoint)
      scores/SCENE/MODEL.json the scene's figures, with the stamp of what made them
      ethucy.json             {"scenes": {SCENE: {MODEL: {ade, fde, fde_joint, n}}}, "mean": ...}
      ethucy.md               the tables beside the published rows, with the caveats
      bench.json              settings and the time of every stage
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from egonav_data import IngestConfig, atomic_path, map_in_processes, write_json_atomic

from .config import ModelConfig, load_config
from .errors import ConfigError, EgonavModelError
from .windows import Windows, WindowSpec

__all__ = [
    "INGEST",
    "MODELS",
    "N_SAMPLES",
    "PUBLISHED",
    "SCENES",
    "SIZES",
    "EthUcyRequest",
    "EthUcySize",
    "PublishedRow",
    "Score",
    "best_of_n",
    "constant_velocity",
    "ingest_scene",
    "markdown_report",
    "run_ethucy",
    "sample_futures",
    "scene_sources",
    "scene_windows",
    "score_samples",
]

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
"""The five leave-one-out scenes, in the order of the published tables."""
SPLIT_FOLDERS = ("train", "val", "test")
MODELS = ("cv", "cv_sampled", "lstm", "diffusion")
"""Our rows: constant velocity, sampled constant velocity, the LSTM, the diffusion model."""
TRAINED = {"cv": "cv", "lstm": "lstm", "diffusion": "traj_only"}
"""Models that have a training run, and the config variant each one is."""
N_SAMPLES = 20
"""Best of 20: the protocol's samples a window (the config carries no sample count)."""
CV_SAMPLED_SIGMA_DEG = 25.0
"""Standard deviation of the angle the sampled constant-velocity model turns the last
velocity by (Schoeller et al. 2020)."""
INGEST = IngestConfig(fps=2.5, max_gap_s=0.4, pose_only=True)
"""The annotations' own rate: every frame is an annotated position (ingest refuses a file
whose rows fall between the 0.4 s grid's times); max_gap_s must be at least one grid step,
and the track reader's 1.5 sample periods (0.6 s) end a segment anyway."""


@dataclass(frozen=True)
class PublishedRow:
    """A published result: best-of-20 ADE / FDE (m), the mean of the five scenes."""

    name: str
    ade: float
    fde: float
    inputs: str
    note: str = ""


PUBLISHED = (
    PublishedRow("Social-GAN 20V-20 (no pooling)", 0.58, 1.18, "trajectory"),
    PublishedRow("Trajectron++ (future-leak fixed)", 0.32, 0.55, "trajectory + neighbours"),
    PublishedRow(
        "MID", 0.21, 0.38, "trajectory + neighbours", "with the future leak; ETH rescaled"
    ),
    PublishedRow("LED", 0.21, 0.33, "trajectory + neighbours"),
)
"""The rows of the issue's table to beat (mean over the scenes, as published)."""
KNOWN_CV = {"cv": (0.53, 1.15), "cv_sampled": (0.42, 0.87)}
"""The constant-velocity figures the field knows (mean over scenes, ADE / FDE independent
minima, m): our harness must reproduce them."""


@dataclass(frozen=True)
class EthUcySize:
    """How much a bench trains: the config, overrides of it, the training steps of each
    trained model, and (tests only) a cap on the test windows a scene."""

    name: str
    steps: dict[str, int]
    config: str = "ethucy"
    overrides: dict[str, Any] = field(default_factory=dict)
    max_test_windows: int | None = None

    def model_config(self, model: str) -> ModelConfig:
        cfg = load_config(self.config, variant=TRAINED[model])
        return cfg.override(self.overrides) if self.overrides else cfg


SIZES = {
    "quick": EthUcySize(
        "quick",
        {"cv": 0, "lstm": 20, "diffusion": 20},
        overrides={
            "unet": {"widths": [16, 32], "attention_heads": 2, "cond_dim": 32},
            "lstm": {"hidden": 16},
            "train": {"batch_size": 32, "val_every": 10, "checkpoint_every": 10},
        },
        max_test_windows=64,
    ),
    "full": EthUcySize("full", {"cv": 0, "lstm": 2000, "diffusion": 6000}),
}


@dataclass(frozen=True)
class EthUcyRequest:
    """What `egonav-bench ethucy` asks for. `data_root` holds the scene folders."""

    data_root: str
    out_dir: str
    scenes: tuple[str, ...] = SCENES
    models: tuple[str, ...] = MODELS
    size: str = "full"
    workers: int = 1
    seed: int = 0
    progress: bool = False
    command: str = ""

    def __post_init__(self) -> None:
        unknown = [s for s in self.scenes if s not in SCENES]
        if unknown or not self.scenes:
            raise ConfigError(
                f"unknown scene(s) {', '.join(unknown) or '(none given)'}; the scenes are "
                f"{', '.join(SCENES)}"
            )
        bad = [m for m in self.models if m not in MODELS]
        if bad or not self.models:
            raise ConfigError(
                f"unknown model(s) {', '.join(bad) or '(none given)'}; the models are "
                f"{', '.join(MODELS)}"
            )
        if self.size not in SIZES:
            raise ConfigError(f"unknown size {self.size!r}; the sizes are {', '.join(SIZES)}")
        if self.workers < 1:
            raise ConfigError(f"workers must be at least 1, got {self.workers}")


@dataclass(frozen=True)
class Score:
    """A model's figures on some windows: means over windows (m) and their count."""

    ade: float
    fde: float
    fde_joint: float
    n: int

    def as_dict(self) -> dict[str, float | int]:
        return {"ade": self.ade, "fde": self.fde, "fde_joint": self.fde_joint, "n": self.n}

    @classmethod
    def mean_of(cls, scores: Sequence[Score]) -> Score:
        """The mean over scenes (each scene weighs the same, as the field averages); n is
        the windows of all of them."""
        return cls(
            float(np.mean([s.ade for s in scores])),
            float(np.mean([s.fde for s in scores])),
            float(np.mean([s.fde_joint for s in scores])),
            int(sum(s.n for s in scores)),
        )


# --------------------------------------------------------------------------- data
def scene_sources(root: str | Path, scene: str) -> dict[str, list[Path]]:
    """The track files of a scene's `train/`, `val/` and `test/` folders, sorted."""
    folder = Path(root) / scene
    out = {split: sorted((folder / split).glob("*.txt")) for split in SPLIT_FOLDERS}
    empty = [split for split, files in out.items() if not files]
    if empty:
        raise ConfigError(
            f"{folder} has no track files in {', '.join(f'{s}/' for s in empty)}; give the "
            "folder that holds the Social-GAN splits (SCENE/train, SCENE/val, SCENE/test)"
        )
    return out


def ingest_scene(root: str | Path, scene: str, dataset: str | Path) -> dict[str, int]:
    """Ingest a scene's split folders into `dataset` at 2.5 Hz, each file with its split
    (resumable: a file already done is skipped). Returns the recordings of each split."""
    from egonav_data import ingest

    counts = {}
    for split, files in scene_sources(root, scene).items():
        report = ingest(files, dataset, INGEST, split=split)
        if not report.ok:
            raise EgonavModelError(f"ingest of {scene}/{split} failed:\n{report.summary()}")
        counts[split] = len(files)
    return counts


def scene_windows(dataset: str | Path, config: ModelConfig, split: str) -> Windows:
    """Every window of a split: each pedestrian at each step with the config's past and
    future (8 + 12 at 2.5 Hz) annotated, stride 1."""
    spec = WindowSpec(config.past_steps, config.future_steps, config.rate_hz, 1)
    return Windows([dataset], spec, split=split)


# --------------------------------------------------------------------------- models
def constant_velocity(
    past: NDArray[np.floating[Any]],
    future_steps: int,
    n_samples: int = 1,
    sigma_deg: float = 0.0,
    rng: np.random.Generator | None = None,
) -> NDArray[np.float64]:
    """Constant-velocity futures (B, n, F, 2) in the ground plane from past states (B, P, >=2):
    the last past displacement v = p_t - p_{t-1} continued, p_t + k v for k = 1 .. F. With
    `sigma_deg` > 0 each sample turns v by its own angle drawn from N(0, sigma_deg) (from
    `rng`), the sampled constant-velocity model."""
    xy = np.asarray(past, np.float64)[..., :2]
    v = xy[:, -1] - xy[:, -2]  # (B, 2)
    b = len(xy)
    angle = np.zeros((b, n_samples))
    if sigma_deg > 0:
        angle = np.deg2rad((rng or np.random.default_rng()).normal(0.0, sigma_deg, (b, n_samples)))
    c, s = np.cos(angle), np.sin(angle)
    turned = np.stack(
        [c * v[:, None, 0] - s * v[:, None, 1], s * v[:, None, 0] + c * v[:, None, 1]], -1
    )
    k = np.arange(1, future_steps + 1, dtype=np.float64)[None, None, :, None]
    out: NDArray[np.float64] = xy[:, -1][:, None, None, :] + k * turned[:, :, None, :]
    return out


def sample_futures(
    run: str | Path,
    windows: Windows,
    rows: NDArray[np.int64],
    n_samples: int = N_SAMPLES,
    seed: int = 0,
    batch: int = 512,
    progress: Callable[[int], None] | None = None,
) -> NDArray[np.float64]:
    """(B, n, F, 2) ground-plane futures of a trained run (its best checkpoint, EMA weights,
    default sampler) for the windows `rows`, in the ego frame of each window, drawn from one
    seeded generator."""
    from .predictor import Predictor

    pred = Predictor.from_checkpoint(run)
    gen = torch.Generator().manual_seed(seed)
    out = []
    for s in range(0, len(rows), batch):
        b = windows.batch(rows[s : s + batch])
        states, _ = pred.sample_ego(b["past"], None, n_samples, generator=gen)
        out.append(states[..., :2])
        if progress is not None:
            progress(len(b["past"]))
    return np.concatenate(out) if out else np.zeros((0, n_samples, windows.spec.future_steps, 2))


# --------------------------------------------------------------------------- metrics
def best_of_n(
    samples: NDArray[np.floating[Any]], truth: NDArray[np.floating[Any]]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Per window: the least ADE over the samples, the least FDE (independently), and the
    FDE of the least-ADE sample (the first of equal ones); samples (B, K, F, D), truth
    (B, F, D) -> three (B,) arrays, m. Window for window these are `metrics.min_ade`,
    `metrics.min_fde` and `metrics.fde_of_best_ade`."""
    err = np.linalg.norm(np.asarray(samples, np.float64) - np.asarray(truth)[:, None], axis=-1)
    ade = err.mean(axis=-1)  # (B, K)
    best = ade.argmin(axis=1)
    joint = err[np.arange(len(err)), best, -1]
    return ade.min(axis=1), err[..., -1].min(axis=1), joint


def score_samples(samples: NDArray[np.floating[Any]], truth: NDArray[np.floating[Any]]) -> Score:
    """The means over windows of `best_of_n`."""
    if len(truth) == 0:
        return Score(math.nan, math.nan, math.nan, 0)
    ade, fde, joint = best_of_n(samples, truth)
    return Score(float(ade.mean()), float(fde.mean()), float(joint.mean()), len(truth))


# --------------------------------------------------------------------------- the bench
def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else ""


def _test_rows(windows: Windows, cap: int | None) -> NDArray[np.int64]:
    n = len(windows)
    if cap is None or n <= cap:
        return np.arange(n, dtype=np.int64)
    return np.unique(np.linspace(0, n - 1, cap).round().astype(np.int64))


def _echo(msg: str) -> None:
    print(msg, flush=True)


def _train(
    dataset: Path, run: Path, model: str, size: EthUcySize, seed: int, progress: bool
) -> Path:
    """Train one model of a scene (resuming a killed run); a run that finished with these
    settings (`bench.json` beside its run.json) is left as it is."""
    from .train import TrainRequest, train

    cfg = size.model_config(model)
    steps = size.steps[model]
    stamp = {"config_hash": cfg.hash(), "steps": steps, "seed": seed, "dataset": str(dataset)}
    done = run / "bench.json"
    if done.exists() and json.loads(done.read_text()) == stamp:
        return run
    req = TrainRequest((str(dataset),), str(run), cfg, max_steps=max(1, steps), seed=seed,
                       device="cpu", progress=progress)  # fmt: skip
    m = train(req).model
    _echo(
        f"    {dataset.name} {model}: {m.steps} steps (from {m.resumed_from}), loss "
        f"{m.last_loss:.4g}, best val {m.best_val_loss:.4g}, {m.seconds:.0f} s"
    )
    write_json_atomic(done, stamp)
    return run


def _scene(req: EthUcyRequest, scene: str, threads: int) -> dict[str, Any]:
    """One scene: ingest, train, score every model, with `threads` torch threads (these
    models are small: one thread a process, and scenes in parallel, use the cores best).
    Each finished step is kept on disk and skipped when the bench is started again."""
    torch.set_num_threads(threads)
    out, size = Path(req.out_dir), SIZES[req.size]
    dataset = out / "data" / scene
    times: dict[str, float] = {}
    t = time.perf_counter()
    ingest_scene(req.data_root, scene, dataset)
    times["ingest"] = time.perf_counter() - t
    cfg = size.model_config("diffusion")
    test = scene_windows(dataset, cfg, "test")
    rows = _test_rows(test, size.max_test_windows)
    truth = test.batch(rows)["future"][..., :2]
    past = test.batch(rows)["past"]
    scores: dict[str, dict[str, Any]] = {}
    for model in req.models:
        t = time.perf_counter()
        path = out / "scores" / scene / f"{model}.json"
        run = out / "runs" / scene / model
        if model in TRAINED:
            _train(dataset, run, model, size, req.seed, req.progress)
            times[f"train {model}"] = time.perf_counter() - t
            t = time.perf_counter()
        stamp = {
            "size": asdict(size),
            "windows": len(rows),
            "n_samples": N_SAMPLES,
            "seed": req.seed,
            "checkpoint": _sha(run / "model" / "best.safetensors") if model in TRAINED else "",
        }
        old = json.loads(path.read_text()) if path.exists() else None
        if old is not None and old.get("stamp") == stamp:
            scores[model] = old["score"]
            continue
        rng = np.random.default_rng([req.seed, SCENES.index(scene)])
        if model == "cv_sampled":
            samples = constant_velocity(
                past, cfg.future_steps, N_SAMPLES, CV_SAMPLED_SIGMA_DEG, rng
            )
        else:
            samples = sample_futures(run, test, rows, N_SAMPLES, seed=req.seed)
        score = score_samples(samples, truth).as_dict()
        times[f"score {model}"] = time.perf_counter() - t
        path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            path, {"stamp": stamp, "score": score, "seconds": times[f"score {model}"]}
        )
        scores[model] = score
        _echo(
            f"    {scene} {model}: ADE {score['ade']:.3f} FDE {score['fde']:.3f} (n {score['n']})"
        )
    return {"scene": scene, "scores": scores, "seconds": times}


LONGEST_FIRST = ("univ", "zara2", "zara1", "hotel", "eth")
"""Scenes by their work (univ's 24,334 test windows dominate), so that parallel workers
start the longest first and the short ones fill in beside it."""


def _scenes_in_processes(req: EthUcyRequest, threads: int) -> list[dict[str, Any]]:
    """`_scene` of every scene, `req.workers` processes at a time, each with `threads` torch
    threads; results in the order of `req.scenes`."""
    order = sorted(req.scenes, key=LONGEST_FIRST.index)
    calls = [(req, s, threads) for s in order]
    results = map_in_processes(
        _scene,
        calls,
        req.workers,
        "egonav_model.ethucy",
        lambda k, exc: {"scene": order[k], "error": f"{type(exc).__name__}: {exc}"},
        fork_ok=False,
    )
    errors = [f"{r['scene']}: {r['error']}" for r in results if "error" in r]
    if errors:
        raise EgonavModelError(
            "scene(s) failed (what finished is kept; run again to go on): " + "; ".join(errors)
        )
    by_scene = {r["scene"]: r for r in results}
    return [by_scene[s] for s in req.scenes]


def run_ethucy(req: EthUcyRequest) -> dict[str, Any]:
    """The whole benchmark (module docstring); returns what `ethucy.json` holds."""
    out = Path(req.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for scene in req.scenes:
        scene_sources(req.data_root, scene)  # every folder checked before any work
    t0 = time.perf_counter()
    cores = os.cpu_count() or 1
    threads = max(1, cores // req.workers)
    if req.workers == 1 or len(req.scenes) == 1:
        before = torch.get_num_threads()
        try:
            results = [_scene(req, s, threads) for s in req.scenes]
        finally:
            torch.set_num_threads(before)
    else:
        results = _scenes_in_processes(req, threads)
    table = {
        "scenes": {r["scene"]: {m: r["scores"][m] for m in req.models} for r in results},
        "mean": {
            m: Score.mean_of([Score(**r["scores"][m]) for r in results]).as_dict()
            for m in req.models
        },
    }
    write_json_atomic(out / "ethucy.json", table)
    bench = {
        "command": req.command,
        "size": asdict(SIZES[req.size]),
        "scenes": list(req.scenes),
        "workers": req.workers,
        "seconds": time.perf_counter() - t0,
        "stages": {r["scene"]: r["seconds"] for r in results},
        "load_average": list(os.getloadavg()),
        "cores": cores,
    }
    write_json_atomic(out / "bench.json", bench)
    with atomic_path(out / "ethucy.md") as tmp:
        tmp.write_text(markdown_report(table, req, bench))
    return table


# --------------------------------------------------------------------------- the report
def _cell(score: dict[str, Any], key2: str = "fde") -> str:
    return f"{score['ade']:.2f} / {score[key2]:.2f}"


def _standing(ours: dict[str, Any], row: PublishedRow) -> str:
    d_ade, d_fde = ours["ade"] - row.ade, ours["fde"] - row.fde
    if d_ade <= 0 and d_fde <= 0:
        word = "at or below"
    elif d_ade > 0 and d_fde > 0:
        word = "above"
    else:
        word = "mixed against"
    return f"{word} {row.name} ({row.ade:.2f} / {row.fde:.2f}): {d_ade:+.2f} / {d_fde:+.2f} m"


def markdown_report(table: dict[str, Any], req: EthUcyRequest, bench: dict[str, Any]) -> str:
    """ethucy.md: the mean and per-scene tables (ADE / FDE, m), our rows beside the published
    ones, where the diffusion model stands against each, and the caveats."""
    scenes = list(table["scenes"])
    models = list(table["mean"])
    every = len(scenes) == len(SCENES)
    lines = [
        "# ETH/UCY, trajectory only (best of 20, m)",
        "",
        "Made by:",
        "",
        "```",
        req.command or f"egonav-bench ethucy -o {req.out_dir}",
        "```",
        "",
        f"Leave one scene out (Social-GAN splits), 8 observed steps (3.2 s), 12 predicted "
        f"(4.8 s) at 2.5 Hz, every pedestrian at every step with 20 annotated steps; best of "
        f"{N_SAMPLES} per agent window, the mean over windows, then over "
        f"{'the five scenes' if every else 'the scenes run: ' + ', '.join(scenes)}. Size "
        f"`{req.size}`, {bench['seconds'] / 60:.1f} min on {bench['cores']} cores (load "
        f"average at the end {bench['load_average'][0]:.1f}).",
        "",
        "## Mean over the scenes" if every else f"## Mean over {', '.join(scenes)} alone",
        "",
    ]
    if not every:  # the published rows are five-scene means: no row to set ours beside
        lines += [
            f"Only {len(scenes)} of the {len(SCENES)} scenes ran, so this mean is not the "
            "benchmark's: the published results (means over all five) are left out of the "
            "table, and the standing against them with it. Run every scene (no --scenes) to "
            "compare.",
            "",
        ]
    lines += [
        "| model | inputs | ADE | FDE | FDE of the best-ADE sample | windows |",
        "|---|---|---|---|---|---|",
    ]
    for m in models:
        s = table["mean"][m]
        lines.append(
            f"| {m} (ours) | trajectory | {s['ade']:.2f} | {s['fde']:.2f} | "
            f"{s['fde_joint']:.2f} | {s['n']} |"
        )
    for row in PUBLISHED if every else ():
        note = f" ({row.note})" if row.note else ""
        lines.append(f"| {row.name}{note} | {row.inputs} | {row.ade:.2f} | {row.fde:.2f} | – | – |")
    lines += [
        "",
        "## Per scene: ADE / FDE (independent minima)",
        "",
        "| model | " + " | ".join(scenes) + " | mean |",
        "|---|" + "---|" * (len(scenes) + 1),
    ]
    for m in models:
        cells = [_cell(table["scenes"][s][m]) for s in scenes]
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {_cell(table['mean'][m])} |")
    lines += [
        "",
        "## Per scene: ADE / FDE of the best-ADE sample",
        "",
        "| model | " + " | ".join(scenes) + " | mean |",
        "|---|" + "---|" * (len(scenes) + 1),
    ]
    for m in models:
        cells = [_cell(table["scenes"][s][m], "fde_joint") for s in scenes]
        lines.append(
            f"| {m} | " + " | ".join(cells) + f" | {_cell(table['mean'][m], 'fde_joint')} |"
        )
    lines += [
        "",
        "| windows | "
        + " | ".join(str(table["scenes"][s][models[0]]["n"]) for s in scenes)
        + " | |",
        "",
    ]
    if "diffusion" in table["mean"]:
        ours = table["mean"]["diffusion"]
        lines += ["## Where the diffusion model stands (mean, ADE / FDE)", ""]
        lines += [f"- {_standing(ours, row)}" for row in (PUBLISHED if every else ())]
        for base in ("cv_sampled", "cv"):
            if base in table["mean"]:
                b = table["mean"][base]
                lines.append(
                    f"- against our {base} ({b['ade']:.2f} / {b['fde']:.2f}): "
                    f"{ours['ade'] - b['ade']:+.2f} / {ours['fde'] - b['fde']:+.2f} m"
                )
        lines.append("")
    lines += [
        "## Caveats",
        "",
        (
            "- The published rows are the papers' means over the five scenes, as quoted in the "
            "issue; their per-scene figures are not reproduced here."
            if every
            else "- The published results are the papers' means over the five scenes, left out "
            "of this report of fewer; their per-scene figures are not reproduced here."
        )
        + " Trajectron++, MID and LED see the neighbours (social context); our models see the "
        "one pedestrian's past alone.",
        "- MID's figures carry the future leak (velocities from np.gradient over the whole "
        "track) and an ETH test set rescaled; ours take nothing from future positions (the "
        "heading is the last past displacement's direction, no velocity is an input) and "
        "use the annotated metres.",
        "- Our windows are every pedestrian at every step with 20 annotated steps, scenes "
        "with a single pedestrian included (Social-GAN's loader drops sequences with one "
        "person), so window counts can differ slightly from other papers'.",
        "- Best of 20 rewards spread: the sampled constant velocity gains 0.1 m ADE over the "
        "deterministic one by turning alone. The LSTM here has no panorama, so its one "
        "deterministic future is its best of 20; deterministic LSTMs trail constant velocity "
        "on these scenes in the literature too (Schoeller et al. 2020).",
        f"- One seed ({req.seed}), one training run a scene and model; size `{req.size}` "
        "trains for a few minutes a scene on the CPU, far less than the published models.",
        "",
    ]
    return "\n".join(lines)
