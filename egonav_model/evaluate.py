"""The evaluation: every model on the same test windows, the metrics of SPEC §6, tables, plots.

    OUT_DIR/
      metrics.md     the table (the paper's Tables 1 and 2): each metric with its 95% interval
      metrics.json   SPEC §9's schema, with the intervals, the curves and the settings
      metrics.csv    one row a model (and the ground truth's own collision-free score)
      samples.png, future_panoramas.png, curves.png   (unless plots are off)

Every model sees the very same windows: those of the test split's recordings where the model
with the longest past (or `EvalRequest.past_steps`, when longer) has its whole past, and every
model has its own (shorter or equal) past at the same t. A model is a run folder or a
checkpoint (any family: the diffusion model, an ablation, a baseline), with each of the
samplers asked for that it has.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from egonav_data import SPLITS, DatasetError, DatasetReader, atomic_path

from . import metrics as M
from .errors import CheckpointError, ConfigError
from .forks import ForkWindow, fork_windows
from .predictor import Predictor
from .windows import RecordingKey, Windows, WindowSpec, assign_splits, pose_only_recordings

__all__ = [
    "EvalEntry",
    "EvalRequest",
    "EvalResult",
    "evaluate",
    "merge_evaluations",
    "merge_summaries",
]

METRIC_KEYS = ("collision_free", "smoothness", "best_of_1", "best_of_k", "min_fde_k")
"""The per-window metrics averaged over windows; `_k` names take the samples' count."""


@dataclass(frozen=True)
class EvalRequest:
    """What `egonav-eval` asks for. `stride` is in model steps between window starts;
    `samplers` None takes each model's default sampler."""

    models: tuple[str, ...]
    datasets: tuple[str, ...]
    out_dir: str
    stride: int = 20
    samplers: tuple[str, ...] | None = None
    n_samples: int = 15
    max_windows: int | None = None
    fork_stride: int = 1
    """Model steps between the fork windows scored (1: every window at a fork; they are
    consecutive frames, so a stride of a few steps keeps the forks and cuts the sampling)."""
    forks: bool = True
    """Score the fork coverage (False: skip it, as a sampler comparison does)."""
    past_steps: int | None = None
    """Where the windows begin: at the first step with this many steps of past (at least the
    longest past of the models; None: that longest past). Give the same value to evaluations
    of different models to score them on the same windows, then `merge_evaluations`."""
    split: str = "test"
    seed: int = 0
    """Seeds the samples: every model draws a batch's noise from the same seeded stream, so
    a model's figures do not depend on which others are evaluated beside it."""
    vaes: tuple[str, ...] = ()
    """VAE checkpoints or run folders to look in for a model's VAE, where its own run no
    longer holds it (each model takes the one whose weights it names)."""
    device: str = "cpu"
    batch_size: int = 16
    plots: bool = True
    progress: bool = False

    def __post_init__(self) -> None:
        for name in ("models", "datasets", "vaes"):  # one path, not its letters
            if isinstance(getattr(self, name), str | Path):
                object.__setattr__(self, name, (str(getattr(self, name)),))


@dataclass
class EvalEntry:
    """One model with one sampler, and what it scored."""

    name: str
    source: str
    predictor: Predictor
    sampler: str
    values: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in METRIC_KEYS})
    cfs_curve: NDArray[np.float64] | None = None
    error_curve: NDArray[np.float64] | None = None
    sample_s: float = 0.0
    trajectories: int = 0
    fork_taken: list[bool] = field(default_factory=list)
    fork_all: list[bool] = field(default_factory=list)

    @property
    def trajectories_per_s(self) -> float:
        return self.trajectories / self.sample_s if self.sample_s > 0 else math.nan


@dataclass
class EvalResult:
    out_dir: str
    windows: int
    entries: list[EvalEntry]
    truth_cfs: list[float]
    files: list[str]
    summary: dict[str, Any]

    def text(self) -> str:
        lines = [markdown_table(self.summary), ""]
        if self.summary.get("left_out"):
            lines.append(
                "left out, pose only (no keyframes, so no visual memory): "
                + ", ".join(self.summary["left_out"])
            )
        return "\n".join([*lines, "wrote " + ", ".join(self.files)])


# --------------------------------------------------------------------------- loading
def _load_models(req: EvalRequest) -> list[tuple[str, Predictor]]:
    if not req.models:
        raise ConfigError("no model given; pass one or more run folders or checkpoints")
    out = []
    for src in req.models:
        p = Path(src)
        if not p.exists():
            raise CheckpointError(f"model {src!r} does not exist; pass a run folder or checkpoint")
        out.append((src, Predictor.from_checkpoint(p, device=req.device, vae=list(req.vaes))))
    return out


def _names(loaded: list[tuple[str, Predictor]]) -> list[str]:
    """The variant's name where it is unique, else the run folder's (then numbered)."""
    variants = [p.config.variant for _, p in loaded]
    names = []
    for (src, _), v in zip(loaded, variants, strict=True):
        if variants.count(v) == 1:
            names.append(v)
            continue
        path = Path(src)
        run = path if path.is_dir() else path.parent.parent
        names.append(f"{v}:{run.name}")
    seen: dict[str, int] = {}
    for i, n in enumerate(names):
        seen[n] = seen.get(n, 0) + 1
        if names.count(n) > 1:
            names[i] = f"{n}#{seen[n]}"
    return names


def _entries(req: EvalRequest, loaded: list[tuple[str, Predictor]]) -> list[EvalEntry]:
    known = sorted({s for _, p in loaded for s in p.samplers})
    if req.samplers is not None:
        unknown = [s for s in req.samplers if s not in known]
        if unknown:
            raise ConfigError(
                f"unknown sampler(s) {', '.join(unknown)}; these models have {', '.join(known)}"
            )
    entries = []
    for (src, pred), name in zip(loaded, _names(loaded), strict=True):
        mine = [s for s in (req.samplers or ()) if s in pred.samplers] or [pred.samplers[0]]
        for s in mine:
            label = name if len(mine) == 1 and s == pred.samplers[0] else f"{name}/{s}"
            entries.append(EvalEntry(label, src, pred, s))
    return entries


def _check_fit(loaded: list[tuple[str, Predictor]]) -> tuple[int, float]:
    """The shared future horizon and rate: metrics over different futures do not compare."""
    first_src, first = loaded[0]
    f, rate = first.config.future_steps, first.config.rate_hz
    for src, p in loaded[1:]:
        if (p.config.future_steps, p.config.rate_hz) != (f, rate):
            raise ConfigError(
                f"models predict different futures: {first_src} {f} steps at {rate:g} Hz, "
                f"{src} {p.config.future_steps} at {p.config.rate_hz:g} Hz; evaluate them "
                "separately"
            )
    return f, rate


def _test_recordings(
    req: EvalRequest,
) -> tuple[list[DatasetReader], list[RecordingKey], list[RecordingKey]]:
    """The datasets' readers, the recordings of the split evaluated, and those of the split
    left out as pose only (no keyframes, so no visual memory to score on)."""
    try:
        readers = [DatasetReader(d) for d in req.datasets]
    except DatasetError as exc:
        raise ConfigError(str(exc)) from None
    splits = assign_splits(readers, req.seed)
    keys = sorted(k for k, s in splits.items() if s == req.split)
    if not keys:
        have = sorted(set(splits.values()))
        raise ConfigError(
            f"no {req.split} recordings in {', '.join(req.datasets)} (their splits: "
            f"{', '.join(have) or 'none'}); ingest some with --split {req.split} "
            "(egonav-ingest, egonav-synth --split)"
        )
    pose_only = pose_only_recordings(
        readers,
        keys,
        lambda key: (
            f"recording {key} has no visual memory (vm/), which the collision-free score "
            f"is measured on; run egonav-build-vm {key.dataset} first"
        ),
    )
    if len(pose_only) == len(keys):
        raise ConfigError(
            f"the {req.split} recordings of {', '.join(req.datasets)} are pose only (ingested "
            "without colour and depth, so no keyframes): the collision-free score is measured "
            "on the visual memory, made from keyframes; evaluate on recordings ingested with "
            "colour and depth, after egonav-build-vm"
        )
    return readers, [k for k in keys if k not in pose_only], pose_only


# --------------------------------------------------------------------------- the windows
def _windows(
    req: EvalRequest,
    readers: list[DatasetReader],
    keys: list[RecordingKey],
    loaded: list[tuple[str, Predictor]],
) -> tuple[Windows, NDArray[np.int64]]:
    """The reference windows (the longest past of the models, or `req.past_steps`) and the
    rows evaluated. A model with a shorter past takes the last steps of the same past: states
    are in E(t) whatever the past's length, so it sees exactly the past its own windows would
    give it."""
    if req.stride < 1:
        raise ConfigError(f"--stride must be at least 1 (model steps), got {req.stride}")
    cfg = loaded[0][1].config
    spec = WindowSpec(_past_steps(req, loaded), cfg.future_steps, cfg.rate_hz, req.stride)
    ref = Windows(readers, spec, recordings=keys, panoramas=True)
    rows = np.arange(len(ref))
    if req.max_windows is not None and len(rows) > req.max_windows:
        rows = np.unique(np.linspace(0, len(rows) - 1, req.max_windows).round().astype(np.int64))
    return ref, rows


def _past_steps(req: EvalRequest, loaded: list[tuple[str, Predictor]]) -> int:
    """The past the windows are cut with: the models' longest, or `req.past_steps`."""
    longest = max(p.config.past_steps for _, p in loaded)
    if req.past_steps is None:
        return longest
    if req.past_steps < longest:
        src = next(s for s, p in loaded if p.config.past_steps == longest)
        raise ConfigError(
            f"--past-steps {req.past_steps} is shorter than the past of {src} ({longest} "
            f"steps); give at least {longest}"
        )
    return req.past_steps


# --------------------------------------------------------------------------- scoring
def _sample(
    entry: EvalEntry, batch: Mapping[str, Any], n_samples: int, gen: torch.Generator
) -> NDArray[np.float64]:
    """An entry's samples for a batch of windows (the last of its past steps, the panorama
    where it sees one), timed into its traj/s; returns the positions (B, K, F, 3) in E(t)."""
    pred = entry.predictor
    past = batch["past"][:, -pred.config.past_steps :]
    pano = batch["panorama"] if pred.config.use_panorama else None
    t0 = time.perf_counter()
    states, _ = pred.sample_ego(past, pano, n_samples, entry.sampler, generator=gen)
    entry.sample_s += time.perf_counter() - t0
    entry.trajectories += states.shape[0] * states.shape[1]
    return np.asarray(states[..., :3], dtype=np.float64)


def _score_batch(
    entry: EvalEntry,
    batch: Mapping[str, Any],
    trees: list[Any],
    dt_s: float,
    n_samples: int,
    gen: torch.Generator,
) -> NDArray[np.float64]:
    """Sample a batch of windows with one entry, score every window; returns the positions
    (B, K, F, 3) in E(t)."""
    truth = batch["future"][..., :3]
    pos = _sample(entry, batch, n_samples, gen)
    for b in range(len(pos)):
        q, p = pos[b], truth[b].astype(np.float64)
        first = M.first_collisions(q, trees[b])
        err = np.linalg.norm(q - p[None], axis=-1)
        ades = err.mean(axis=1)
        v = entry.values
        v["collision_free"].append(float(first.mean()))
        v["smoothness"].append(M.smoothness_of_samples(q, p, dt_s))
        v["best_of_1"].append(float(ades[0]))
        v["best_of_k"].append(float(ades.min()))
        v["min_fde_k"].append(float(err[:, -1].min()))
        curve = M.collision_free_curve(q, trees[b])
        errs = err[int(ades.argmin())]
        entry.cfs_curve = curve if entry.cfs_curve is None else entry.cfs_curve + curve
        entry.error_curve = errs if entry.error_curve is None else entry.error_curve + errs
    return pos


def evaluate(req: EvalRequest) -> EvalResult:
    """Score every model of `req` on the test windows and write the tables (and plots)."""
    from tqdm import tqdm

    if req.n_samples < 1:
        raise ConfigError(f"--n-samples must be at least 1, got {req.n_samples}")
    if req.batch_size < 1:
        raise ConfigError(f"batch size must be at least 1, got {req.batch_size}")
    if req.fork_stride < 1:
        raise ConfigError(f"--fork-stride must be at least 1 (model steps), got {req.fork_stride}")
    if req.split not in SPLITS:
        raise ConfigError(f"--split {req.split!r} is not a split; use one of {', '.join(SPLITS)}")
    loaded = _load_models(req)
    f_steps, rate = _check_fit(loaded)
    past = _past_steps(req, loaded)
    entries = _entries(req, loaded)
    readers, keys, pose_only = _test_recordings(req)
    ref_w, eval_rows = _windows(req, readers, keys, loaded)
    if not len(eval_rows):
        raise ConfigError("no test window to evaluate")
    dt_s = 1.0 / rate
    truth_cfs: list[float] = []
    keep: dict[str, Any] = {"truth": [], "past": [], "pos": [], "frame": [], "rec": [], "row": []}
    show = entries[0]  # what the pictures show: the first model given
    bar = tqdm(total=len(eval_rows), desc="eval", unit="window", disable=not req.progress)
    for s in range(0, len(eval_rows), req.batch_size):
        rows = eval_rows[s : s + req.batch_size]
        ref = ref_w.batch(rows)
        truth = ref["future"][..., :3]
        trees = [M.collision_tree(p) for p in ref["panorama"]]
        truth_cfs += [
            float(M.first_collisions(t[None].astype(np.float64), tree)[0])
            for t, tree in zip(truth, trees, strict=True)
        ]
        for entry in entries:  # the same stream for each: see EvalRequest.seed
            gen = torch.Generator().manual_seed(req.seed * 1_000_003 + s * 101)
            pos = _score_batch(entry, ref, trees, dt_s, req.n_samples, gen)
            if entry is show:
                keep["pos"].append(pos.astype(np.float32))
        keep["truth"].append(truth)
        keep["past"].append(ref["past"][..., :3])
        keep["frame"].append(ref["frame_index"])
        keep["rec"].append(ref["recording"])
        keep["row"].append(rows)
        bar.update(len(rows))
    bar.close()
    n = len(eval_rows)
    forks = _fork_coverage(req, readers, keys, loaded, entries) if req.forks else {"skipped": True}
    summary = _summary(req, entries, truth_cfs, n, f_steps, dt_s, past)
    summary["forks"] = forks
    summary["left_out"] = [str(k) for k in pose_only]
    for e in entries:
        if e.fork_taken:
            summary["models"][e.name]["forks"] = {
                "windows": len(e.fork_taken),
                "covers_taken": float(np.mean(e.fork_taken)),
                "covers_all": float(np.mean(e.fork_all)),
            }
    out = Path(req.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = _write_tables(out, summary)
    for picture in PICTURES:
        (out / picture).unlink(missing_ok=True)  # an earlier evaluation's, in this folder
    if req.plots:
        from .plots import write_eval_plots

        files += write_eval_plots(
            out,
            ref_w,
            {k: np.concatenate(v) for k, v in keep.items()},
            show,
            entries,
            dt_s,
            req.seed,
        )
    return EvalResult(str(out), n, entries, truth_cfs, files, summary)


# --------------------------------------------------------------------------- forks
def fork_rows(
    every: Windows, fork_stride: int = 1
) -> tuple[list[tuple[int, ForkWindow]], dict[str, str]]:
    """The windows of `every` (windows at every step) that stand at a fork, as (row of
    `every`, ForkWindow), one every `fork_stride` steps of each fork; and, per recording
    without any, the reason (no sidecar, no fork ahead, ...)."""
    found: list[tuple[int, ForkWindow]] = []
    reasons: dict[str, str] = {}
    for r, rec in enumerate(every.recordings):
        frames = every.index[every.index[:, 0] == r, 1]
        scan = fork_windows(rec.reader, rec.key.recording_id, every.spec, frames=frames)
        if scan.reason:
            reasons[str(rec.key)] = scan.reason
        row_of = {int(f): i for i, f in enumerate(every.index[:, 1]) if every.index[i, 0] == r}
        seen: dict[int, int] = {}
        for w in scan.windows:
            n = seen[w.fork_id] = seen.get(w.fork_id, -1) + 1
            if n % fork_stride == 0:
                found.append((row_of[w.frame_index], w))
    return found, reasons


def _fork_coverage(
    req: EvalRequest,
    readers: list[DatasetReader],
    keys: list[RecordingKey],
    loaded: list[tuple[str, Predictor]],
    entries: list[EvalEntry],
) -> dict[str, Any]:
    """Multi-modality at forks (synthetic recordings, whose sidecar records the forks and the
    branch taken): for every window at a fork (every step, not only the evaluated stride), does
    some sample follow the branch taken, and does every open branch get a sample."""
    cfg = loaded[0][1].config
    spec = WindowSpec(_past_steps(req, loaded), cfg.future_steps, cfg.rate_hz, 1)
    every = Windows(readers, spec, recordings=keys, panoramas=True)
    found, reasons = fork_rows(every, req.fork_stride)
    for s in range(0, len(found), req.batch_size):
        part = found[s : s + req.batch_size]
        batch = every.batch([row for row, _ in part])
        for entry in entries:
            gen = torch.Generator().manual_seed(req.seed * 7_000_003 + s * 101)
            for (_, fw), q in zip(part, _sample(entry, batch, req.n_samples, gen), strict=True):
                taken, every_branch = M.branch_coverage(q, list(fw.branches), fw.taken)
                entry.fork_taken.append(bool(taken))
                entry.fork_all.append(bool(every_branch))
    return {
        "windows": len(found),
        "forks": len({(int(every.index[row, 0]), w.fork_id) for row, w in found}),
        "stride": req.fork_stride,
        "without_forks": reasons,
        "rule": "windows whose recorded future passes a fork 1 m or more ahead and clearly "
        "enters the branch taken (egonav_model.forks); a sample follows the branch its end "
        "point is nearest, within 1 m of it and 1 m or more along it",
    }


# --------------------------------------------------------------------------- tables
def _k_name(key: str, k: int) -> str:
    return key.replace("_k", f"_{k}")


def _summary(
    req: EvalRequest,
    entries: list[EvalEntry],
    truth_cfs: list[float],
    windows: int,
    future_steps: int,
    dt_s: float,
    past_steps: int,
) -> dict[str, Any]:
    k = req.n_samples
    models: dict[str, Any] = {}
    for e in entries:
        row: dict[str, Any] = {}
        ci: dict[str, list[float | None]] = {}
        for key in METRIC_KEYS:
            iv = M.mean_interval(e.values[key])
            row[_k_name(key, k)] = _num(iv.mean)
            ci[_k_name(key, k)] = [_num(iv.low), _num(iv.high)]
            if key == "smoothness" and iv.n_left_out:
                row["smoothness_left_out"] = iv.n_left_out
        cfg = e.predictor.config
        row |= {
            "trajectories_per_s": _num(e.trajectories_per_s),
            "windows": windows,
            "ci95": ci,
            "sampler": e.sampler,
            "family": cfg.family,
            "variant": cfg.variant,
            "stochastic": bool(e.predictor.model.stochastic),
            "source": e.source,
            "curves": {
                "collision_free_share": _list(e.cfs_curve, windows),
                "best_error_m": _list(e.error_curve, windows),
            },
        }
        models[e.name] = row
    iv = M.mean_interval(truth_cfs)
    models["ground_truth"] = {
        "collision_free": _num(iv.mean),
        "ci95": {"collision_free": [_num(iv.low), _num(iv.high)]},
        "windows": windows,
    }
    return {
        "models": models,
        "dataset": list(req.datasets),
        "split": req.split,
        "windows": windows,
        "stride_steps": req.stride,
        "n_samples": k,
        "future_steps": future_steps,
        "past_steps": past_steps,
        "dt_s": dt_s,
        "seed": req.seed,
        "metrics": {
            "collision_free": f"steps 0..{future_steps - 1}, higher is better (docs/evaluation.md)",
            "smoothness": "1 / (speed + acceleration error), higher is better",
            "best_of_1": "ADE of the first sample, m",
            f"best_of_{k}": f"min ADE over {k} samples, m",
            f"min_fde_{k}": f"min FDE over {k} samples, m",
            "trajectories_per_s": "sampled futures per second of sampling (VAE encoding "
            "included), in batches of the evaluation",
            "ci95": "normal 95% interval over windows (overlapping windows are correlated)",
        },
    }


def _num(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def _list(curve: NDArray[np.float64] | None, windows: int) -> list[float]:
    if curve is None:
        return []
    return [round(float(v), 5) for v in curve / windows]


def _columns(summary: dict[str, Any]) -> list[str]:
    k = summary["n_samples"]
    return ["collision_free", "smoothness", "best_of_1", f"best_of_{k}", f"min_fde_{k}"]


def markdown_table(summary: dict[str, Any]) -> str:
    cols = _columns(summary)
    head = ["model", "CFS ↑", "smoothness ↑", "best of 1 ↓", f"best of {summary['n_samples']} ↓",
            f"minFDE {summary['n_samples']} ↓", "traj/s"]  # fmt: skip
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    marked = False
    for name, row in summary["models"].items():
        cells = [name]
        for c in cols:
            v = row.get(c)
            if v is None:
                cells.append("–")
                continue
            lo, hi = row["ci95"].get(c, [None, None])
            digits = 1 if c == "collision_free" else (2 if c == "smoothness" else 3)
            band = f" ± {(hi - lo) / 2:.{digits}f}" if lo is not None and hi is not None else ""
            det = "†" if c.startswith(("best_of_", "min_fde")) and c != "best_of_1" else ""
            mark = det if row.get("stochastic") is False else ""
            marked |= bool(mark)
            cells.append(f"{v:.{digits}f}{band}{mark}")
        tps = row.get("trajectories_per_s")
        cells.append("–" if tps is None else f"{tps:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    if marked:
        k = summary["n_samples"]
        lines += [
            "",
            f"† a deterministic model: its {k} samples are one prediction, so best of {k} "
            "equals best of 1 (the paper's N/A).",
        ]
    return "\n".join(lines)


def forks_table(summary: dict[str, Any]) -> str:
    """Fork coverage per model, or a line saying why there is none."""
    forks = summary.get("forks", {})
    if forks.get("skipped"):
        return "Fork coverage not scored in this evaluation."
    if not forks.get("windows"):
        return "No window at a fork (fork coverage needs synthetic recordings with their sidecars)."
    k = summary["n_samples"]
    every = f" (one every {forks['stride']} steps)" if forks.get("stride", 1) > 1 else ""
    lines = [
        f"{forks['windows']} windows at {forks['forks']} forks{every}; share of windows whose "
        f"{k} samples follow:",
        "",
        "| model | the branch taken ↑ | every open branch ↑ |",
        "|---|---|---|",
    ]
    for name, row in summary["models"].items():
        f = row.get("forks")
        if f:
            lines.append(f"| {name} | {f['covers_taken']:.2f} | {f['covers_all']:.2f} |")
    return "\n".join(lines)


def _write_tables(out: Path, summary: dict[str, Any]) -> list[str]:
    k = summary["n_samples"]
    md = [
        f"# Evaluation on {summary['windows']} {summary['split']} windows",
        "",
        f"Datasets: {', '.join(summary['dataset'])}; windows every {summary['stride_steps']} "
        f"steps; {k} samples a window; ± is half the 95% interval over windows.",
        "",
        markdown_table(summary),
        "",
        "CFS: index of the first collided step (0..{}), averaged over samples; the ground "
        "truth row is the recorded future's own score.".format(summary["future_steps"] - 1),
        "",
        "## At forks",
        "",
        forks_table(summary),
        "",
    ]
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text("\n".join(md))
    with atomic_path(out / "metrics.json") as tmp:  # in the table's order, not sorted
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    buf = io.StringIO()
    cols = _columns(summary)
    writer = csv.writer(buf)
    writer.writerow(["model", *cols, *(f"{c}_ci95_low" for c in cols),
                     *(f"{c}_ci95_high" for c in cols), "trajectories_per_s", "windows",
                     "sampler", "family"])  # fmt: skip
    for name, row in summary["models"].items():
        ci = row.get("ci95", {})
        writer.writerow(
            [
                name,
                *(_cell(row.get(c)) for c in cols),
                *(_cell(ci.get(c, [None, None])[0]) for c in cols),
                *(_cell(ci.get(c, [None, None])[1]) for c in cols),
                _cell(row.get("trajectories_per_s")),
                row.get("windows"),
                row.get("sampler", ""),
                row.get("family", ""),
            ]
        )
    with atomic_path(out / "metrics.csv") as tmp:
        tmp.write_text(buf.getvalue())
    return [str(out / n) for n in ("metrics.md", "metrics.json", "metrics.csv")]


def _cell(v: object) -> str:
    return "" if v is None else str(v)


MERGE_KEYS = ("dataset", "split", "windows", "stride_steps", "n_samples", "future_steps",
              "past_steps", "dt_s", "seed")  # fmt: skip
"""What evaluations merged into one table must share: the same windows, sampled alike."""
_MERGE_FIX = {
    "dataset": "evaluate each on the same dataset",
    "split": "give each the same --split",
    "future_steps": "only models of the same horizon and rate compare",
    "dt_s": "only models of the same horizon and rate compare",
    "stride_steps": "give each the same --stride",
    "n_samples": "give each the same --n-samples",
    "seed": "give each the same --seed",
    "past_steps": "give each the same --past-steps (at least the longest past of all the models)",
    "windows": "give each the same --past-steps (at least the longest past of all the models) "
    "and --max-windows",
}
PLOTS_OF_ONE = ("samples.png", "future_panoramas.png")
"""The pictures of one model, taken over from the first part that has them."""
PICTURES = (*PLOTS_OF_ONE, "curves.png")
"""Every picture an evaluation writes (`plots.write_eval_plots`)."""


def _merge_value(part: dict[str, Any], key: str) -> Any:
    if key == "dataset":  # the same folder however it was written
        return [str(Path(d).resolve()) for d in part.get(key) or []]
    return part.get(key)


def merge_summaries(parts: Sequence[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """One evaluation's summary from evaluations of different models on the same windows
    (`parts`: (where each is from, its metrics.json)); raises ConfigError where they do not
    fit: other windows or settings, another ground truth, a model name twice."""
    if not parts:
        raise ConfigError("no evaluation to merge")
    for src, part in parts:
        if not isinstance(part.get("models"), dict) or "ground_truth" not in part["models"]:
            raise ConfigError(f"{src} is not an evaluation's metrics.json (no models and ground "
                              "truth in it); give the folders egonav-eval wrote")  # fmt: skip
        if "past_steps" not in part:
            raise ConfigError(
                f"{src} was written by an older egonav-eval, whose windows and draws are not "
                "known to match; evaluate it again with --past-steps"
            )
    first_src, first = parts[0]
    models: dict[str, Any] = {}
    where: dict[str, str] = {}
    forks: dict[str, Any] = {"skipped": True}
    forks_src = ""
    for src, part in parts:
        for key in MERGE_KEYS:
            mine, theirs = _merge_value(part, key), _merge_value(first, key)
            if mine != theirs:
                raise ConfigError(
                    f"{src} and {first_src} differ in {key} ({part.get(key)!r} against "
                    f"{first.get(key)!r}): only evaluations of the same windows, samples and "
                    f"seed merge ({_MERGE_FIX[key]})"
                )
        truth = part["models"]["ground_truth"].get("collision_free")
        want = first["models"]["ground_truth"].get("collision_free")
        if truth != want:
            raise ConfigError(
                f"{src} and {first_src} score the ground truth differently ({truth} against "
                f"{want}): they were made on different visual memories; evaluate each on the "
                "same dataset, after the same egonav-build-vm"
            )
        f = part.get("forks", {"skipped": True})
        if not f.get("skipped"):
            if not forks.get("skipped") and _fork_windows(f) != _fork_windows(forks):
                raise ConfigError(
                    f"{src} and {forks_src} scored other fork windows ((windows, forks, stride) "
                    f"{_fork_windows(f)} against {_fork_windows(forks)}); give each the same "
                    "--fork-stride and --past-steps"
                )
            forks, forks_src = f, src
        for name, row in part["models"].items():
            if name == "ground_truth":
                continue
            if name in models:
                raise ConfigError(
                    f"model {name!r} is in both {where[name]} and {src} (from "
                    f"{models[name].get('source')} and {row.get('source')}); merge each model "
                    "once, or evaluate runs of the same variant together, which names them "
                    "by their run folders"
                )
            models[name], where[name] = row, src
    models["ground_truth"] = first["models"]["ground_truth"]
    return {**first, "models": models, "forks": forks}


def _fork_windows(forks: dict[str, Any]) -> tuple[Any, ...]:
    return (forks.get("windows"), forks.get("forks"), forks.get("stride"))


def merge_evaluations(parts: Sequence[str | Path], out_dir: str | Path,
                      plots: bool = True) -> dict[str, Any]:  # fmt: skip
    """Evaluation folders of different models on the same windows (each `egonav-eval` with
    the same settings and `--past-steps`) as one: the tables, the curves of every model, and
    the pictures of one model (the first part's that has them). Returns the summary."""
    import shutil

    found = []
    folders = []
    for p in parts:
        path = Path(p) / "metrics.json" if Path(p).is_dir() else Path(p)
        folders.append(path.parent)
        try:
            found.append((str(p), read_metrics(path)))
        except (OSError, ValueError) as exc:
            raise ConfigError(
                f"{p} is not an evaluation (its metrics.json does not read: {exc}); give the "
                "folders egonav-eval wrote"
            ) from None
    summary = merge_summaries(found)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_tables(out, summary)
    if plots:
        from .plots import curves_figure

        curves = [
            (name, np.asarray(c["collision_free_share"]), np.asarray(c["best_error_m"]))
            for name, row in summary["models"].items()
            if (c := row.get("curves")) and c.get("collision_free_share")
        ]
        curves_figure(out / "curves.png", curves, float(summary["dt_s"]))
        for picture in PLOTS_OF_ONE:
            have = next((f / picture for f in folders if (f / picture).exists()), None)
            if have is not None:
                with atomic_path(out / picture) as tmp:
                    shutil.copyfile(have, tmp)
            else:  # not one of an older merge's
                (out / picture).unlink(missing_ok=True)
    else:
        for picture in PICTURES:
            (out / picture).unlink(missing_ok=True)
    return summary


def read_metrics(path: str | Path) -> dict[str, Any]:
    """metrics.json of an evaluation folder (or the file)."""
    p = Path(path)
    data: dict[str, Any] = json.loads((p / "metrics.json" if p.is_dir() else p).read_text())
    return data


def model_names(summary: dict[str, Any]) -> Sequence[str]:
    return [n for n in summary["models"] if n != "ground_truth"]
