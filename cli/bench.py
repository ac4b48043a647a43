"""egonav-bench: the whole pipeline, from synthetic recordings to the paper's tables.

    egonav-bench synthetic -o OUT [--size small|full] [--workers N]

OUT/
  recordings/     train, val and test walks (disjoint seeds), each with its ground-truth sidecar
  dataset/        ingested, with the visual memory (ground-truth segmentation)
  runs/NAME/      one run a model: the diffusion model (it trains the VAE the others share),
                  its ablations and the baselines
  latents/        the VM latents of every recording, encoded once a VAE for all its runs
  eval/           every model on the test windows (metrics.md, .json, .csv and the plots)
  eval_parts/     with --workers N: each model's own evaluation, on the same windows, which
                  eval/ merges
  eval_samplers/  the diffusion model with the hybrid, DDPM and DDIM samplers, fewer windows
  results.md      both tables, the pictures, the command and the stage timings
  bench.json      what each stage did and how long it took

With `--workers N` the recordings are made N at a time, ingest and build-vm take N processes,
and the runs train and are evaluated N jobs at a time in processes of cores / N torch
threads each: the diffusion run's VAE and the runs that need no VAE of its first, the runs on
it once it is done, each model's evaluation once its run is. With one worker the evaluation
samples every model in one process on every core.

Every stage is resumable: a killed bench started again redoes nothing finished (recordings
with their sidecar are kept, ingest and build-vm skip what they did, runs resume from their
last checkpoint, an evaluation whose models have not changed is kept).
"""

from __future__ import annotations

import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import click

from .common import EXIT_FAILED, handle_errors

MODELS = (
    "diffusion",
    "no_attention",
    "rgbd_only",
    "no_vm_prediction",
    "markov_past",
    "traj_only",
    "cv",
    "lstm",
    "cxa",
)
"""The models of the paper's Tables 1 and 2, in the order of the table."""
OWN_VAE = ("diffusion", "rgbd_only")
"""Runs that train a VAE: the diffusion run's is shared by the rest; the RGBD-only ablation
needs one without the class channel."""


@dataclass(frozen=True)
class BenchSize:
    """How big a bench is: recordings (count x seconds per split), camera, model config and
    the training steps of each model."""

    name: str
    recordings: dict[str, tuple[int, float]]
    resolution: tuple[int, int]
    config: str
    vae_steps: int
    steps: dict[str, int]
    eval_stride: int
    sampler_windows: int
    fork_stride: int = 1
    overrides: dict[str, Any] = field(default_factory=dict)
    ingest: dict[str, Any] = field(default_factory=dict)
    """Ingest settings other than the defaults (IngestConfig's names)."""

    def steps_of(self, model: str) -> int:
        return self.steps.get(model, self.steps["default"])


SIZES = {
    "small": BenchSize(
        "small",
        {"train": (2, 30.0), "val": (1, 20.0), "test": (1, 30.0)},
        (160, 120),
        "tiny",
        vae_steps=150,
        steps={"default": 300, "cv": 0},
        eval_stride=10,
        sampler_windows=8,
    ),
    "full": BenchSize(
        "full",
        {"train": (6, 60.0), "val": (2, 40.0), "test": (3, 60.0)},
        # 320x240, not 160x120: the Canny cleanup (SPEC §3.2, in 8-bit codes of 10 m a
        # pixel) reads the floor's own depth gradient as edges where a pixel spans much, and
        # at 160x120 kept 41% of the depth between 2 and 4 m (none farther), so the VM ended
        # before most forks; at 320x240 90% (docs/results.md)
        (320, 240),
        "cpu",
        vae_steps=1500,
        steps={"default": 2500, "lstm": 1500, "cxa": 1500, "cv": 0},
        eval_stride=10,
        # 24, not 12 or 16: on 12 windows all three samplers scored the ground truth's CFS
        # (99.0), and the comparison said nothing (docs/results.md)
        sampler_windows=24,
        fork_stride=4,
        # the cleanup as on the D455's own 848 px width: at 320x240 it keeps 45% of the
        # depth 4-6 m away against none, and the diffusion model's samples covered the
        # branch taken at 96% of fork windows against 88% (docs/results.md)
        ingest={"canny_width": 848},
    ),
}
SEEDS = {"train": 1000, "val": 2000, "test": 3000}
"""Seed bases of each split: scenes of different splits never share a seed."""


def _checkpoint_id(path: Path) -> str:
    """What a checkpoint holds (its metadata, with the digest of its tensors), hashed in key
    order: a checkpoint saved again with the same content keeps its id, though safetensors
    writes the metadata keys in no fixed order."""
    if not path.exists():
        return ""
    from safetensors import safe_open

    with safe_open(str(path), "pt") as f:
        meta = f.metadata() or {}
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:16]


class _Stages:
    """bench.json: each stage's figures, written after every stage."""

    def __init__(self, out: Path, size: BenchSize) -> None:
        self.path = out / "bench.json"
        old = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.data: dict[str, Any] = old if old.get("size") == size.name else {}
        self.data["size"] = size.name
        self.data.setdefault("stages", {})

    def done(self, name: str, kept: bool = False, **figures: Any) -> None:
        """Record a stage's figures. `kept`: the stage found its work done (a re-run), so the
        figures of the run that did it stay."""
        from egonav_data import write_json_atomic

        if kept and name in self.data["stages"]:
            return
        self.data["stages"][name] = figures
        write_json_atomic(self.path, self.data)


def _echo(msg: str) -> None:
    click.echo(msg)
    sys.stdout.flush()


def _same_synth(sidecar: dict[str, Any], cfg: Any) -> bool:
    """Whether a sidecar's recording was made with `cfg`, whatever its ray-casting threads."""
    old = dict(sidecar.get("config") or {})
    want = asdict(cfg)
    old.pop("threads", None)
    want.pop("threads", None)
    return old == want


def _recordings(out: Path, size: BenchSize, workers: int) -> tuple[list[Path], int]:
    """The size's recordings (made where missing or made with another config) and how many
    were made now."""
    from egonav_data import cores_a_worker, map_in_processes
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    folder = out / "recordings"
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    todo: list[tuple[Path, SynthConfig]] = []
    w, h = size.resolution
    # one ray-casting thread a worker when several run at once (threads do not change what
    # is rendered, so a recording made with other threads is kept)
    threads = cores_a_worker(workers) if workers > 1 else 0
    for split, (count, seconds) in size.recordings.items():
        for i in range(count):
            seed = SEEDS[split] + i
            cfg = SynthConfig(
                duration_s=seconds, width=w, height=h, seed=seed, split=split, threads=threads
            )
            path = folder / f"{split}_{seed}.mcap"
            sidecar = Path(str(path) + ".json")
            same = sidecar.exists() and _same_synth(json.loads(sidecar.read_text()), cfg)
            if not (path.exists() and same):
                todo.append((path, cfg))
            paths.append(path)
    if workers > 1 and len(todo) > 1:  # one recording a process (each writes atomically)

        def failed(k: int, exc: BaseException) -> None:
            raise RuntimeError(f"synthetic recording {todo[k][0].name} failed: {exc}") from exc

        map_in_processes(
            write_synthetic_recording, todo, workers, "egonav_data.synth", failed
        )  # fmt: skip
    else:
        for path, cfg in todo:
            write_synthetic_recording(path, cfg)
    return paths, len(todo)


def _config(size: BenchSize, model: str) -> Any:
    from egonav_model.config import load_config

    cfg = load_config(size.config, variant=model)
    return cfg.override(size.overrides) if size.overrides else cfg


def _needs_shared_vae(model: str, cfg: Any) -> bool:
    """Whether a model's run (config `cfg`) takes the diffusion run's VAE: it sees the VM and
    trains no VAE of its own."""
    return model not in OWN_VAE and bool(cfg.use_panorama)


def _train(
    out: Path, size: BenchSize, model: str, dataset: Path, progress: bool, vae_only: bool = False
) -> tuple[Path, bool]:
    """Train (or resume) one model's run (`vae_only`: its VAE alone); returns the run folder
    and whether it did any training step now (False: it found the run finished)."""
    from egonav_model.train import TrainRequest, train

    run = out / "runs" / model
    cfg = _config(size, model)
    shared = str(out / "runs" / "diffusion") if _needs_shared_vae(model, cfg) else None
    req = TrainRequest(
        (str(dataset),),
        str(run),
        cfg,
        max_steps=max(1, size.steps_of(model)),
        vae_steps=size.vae_steps,
        vae=shared,
        progress=progress,
        vae_only=vae_only,
        latent_cache=str(out / "latents"),  # one encoding a VAE for all its runs
    )
    summary = train(req)
    _echo("      " + summary.text().replace("\n", "\n      "))
    stages = [st for st in (summary.vae, summary.model) if st is not None]
    worked = any(st.steps > 0 and not st.finished_before for st in stages)
    return run, worked


VAE_JOB = "diffusion's VAE"
"""The job that trains the diffusion run's VAE alone, which the other VM runs share."""
SAMPLERS_JOB = "eval samplers"
"""The job that scores the diffusion model with each of its samplers."""
EVAL_PARTS = "eval_parts"
"""OUT/eval_parts/NAME: one model's evaluation, when the bench evaluates in its workers."""
EVAL_ORDER = ("diffusion", "rgbd_only", "markov_past", "no_vm_prediction", "traj_only",
              "no_attention", "lstm", "cxa", "cv")  # fmt: skip
"""The evaluations by their measured length, longest first."""
WORK_ORDER = (
    VAE_JOB,
    "rgbd_only",
    "cxa",
    "diffusion",
    "no_vm_prediction",
    "no_attention",
    "markov_past",
    "traj_only",
    "lstm",
    "cv",
    SAMPLERS_JOB,
    *(f"eval {m}" for m in EVAL_ORDER),
)
"""The order in which the parallel workers take the jobs, each once what it waits for is
done: the two VAEs first, then the longest runs of the full bench (by their measured
minutes), then the evaluations, longest first, so that the lanes end close together."""


def _job(
    out: Path, size: BenchSize, dataset: Path, threads: int, job: str, model: str,
    evaluation: dict[str, Any],
) -> dict[str, Any]:  # fmt: skip
    """One job in a worker process with `threads` torch threads: a run trained (or its VAE
    alone), or an evaluation (`evaluation`: its folder's name and `_evaluate`'s settings)."""
    import torch

    torch.set_num_threads(threads)
    t = time.perf_counter()
    if evaluation:
        kw = dict(evaluation)
        name = kw.pop("name")
        _, kept = _evaluate(out, name, [out / "runs" / model], dataset, False, **kw)
        return {"model": model, "worked": not kept, "seconds": time.perf_counter() - t}
    _, worked = _train(out, size, model, dataset, False, job == VAE_JOB)
    return {"model": model, "worked": worked, "seconds": time.perf_counter() - t}


def _failed_job(names: list[str]) -> Any:
    from egonav_data.pipeline.parallel import PrerequisiteFailed

    def failed(k: int, exc: BaseException) -> dict[str, Any]:
        if isinstance(exc, PrerequisiteFailed):
            return {"model": names[k], "error": "not run (a job it waits for failed)"}
        return {"model": names[k], "error": f"{type(exc).__name__}: {exc}"}

    return failed


def _eval_settings(size: BenchSize) -> dict[str, Any]:
    return {"stride": size.eval_stride, "fork_stride": size.fork_stride}


def _sampler_settings(size: BenchSize) -> dict[str, Any]:
    return {
        "stride": size.eval_stride,
        "samplers": ("hybrid", "ddpm", "ddim"),
        "max_windows": size.sampler_windows,
        "plots": False,
        "forks": False,
    }


def _train_and_evaluate(
    out: Path, size: BenchSize, chosen: list[str], dataset: Path, workers: int, progress: bool,
    stages: _Stages,
) -> tuple[dict[str, Any], dict[str, Any] | None]:  # fmt: skip
    """Every chosen model trained (or resumed) and evaluated; returns the evaluation's summary
    and the sampler comparison's (None where there is none)."""
    with_samplers = bool(size.sampler_windows) and "diffusion" in chosen
    if workers > 1 and len(chosen) > 1:
        return _in_workers(out, size, chosen, dataset, workers, stages, with_samplers)
    held = stages.data["stages"]
    for name in [k for k, v in held.items() if v.get("parallel") or "wall" in k]:
        del held[name]  # an earlier run's in workers: side-by-side times do not add up here
    for model in chosen:
        t = time.perf_counter()
        _echo(f"    {model}")
        _, worked = _train(out, size, model, dataset, progress)
        stages.done(f"train {model}", not worked, seconds=time.perf_counter() - t)
    _echo("[5/5] egonav-eval")
    runs = [out / "runs" / m for m in chosen]
    t = time.perf_counter()
    table, kept = _evaluate(out, "eval", runs, dataset, progress, **_eval_settings(size))
    stages.done("eval", kept, seconds=time.perf_counter() - t)
    samplers = None
    if with_samplers:
        t = time.perf_counter()
        samplers, kept = _evaluate(
            out, "eval_samplers", [out / "runs" / "diffusion"], dataset, progress,
            **_sampler_settings(size),
        )  # fmt: skip
        stages.done(SAMPLERS_JOB, kept, seconds=time.perf_counter() - t)
    return table, samplers


def _in_workers(
    out: Path, size: BenchSize, chosen: list[str], dataset: Path, workers: int,
    stages: _Stages, with_samplers: bool,
) -> tuple[dict[str, Any], dict[str, Any] | None]:  # fmt: skip
    """The runs and their evaluations, `workers` jobs at a time, each in a process of cores /
    workers torch threads, in `WORK_ORDER`. The diffusion run's VAE is a job of its own, and
    the runs on it (the diffusion model included) start as soon as it is done, while the
    RGBD-only ablation (its own VAE) and the runs that see no VM need nothing first. Each
    model's evaluation waits for its run, the sampler comparison for the diffusion run; the
    evaluations cut their windows with the longest past of all the models, so that they score
    the same windows, and are merged into OUT/eval. These models are small: on 2 cores two
    one-thread trainings step through 1.34x the windows a second of one two-thread training.
    A job that fails is reported once the others are done; what finished is kept."""
    from egonav_data import cores_a_worker, map_in_processes
    from egonav_model.errors import EgonavModelError
    from egonav_model.evaluate import merge_evaluations

    threads = cores_a_worker(workers)
    configs = {m: _config(size, m) for m in chosen}
    shares = {m: _needs_shared_vae(m, cfg) for m, cfg in configs.items()}
    past = max(cfg.past_steps for cfg in configs.values())
    # the pictures a joint evaluation draws: the samples of the first model, the future
    # panoramas of the first that predicts VM latents
    pictured = {chosen[0], *[m for m in chosen if configs[m].predict_latents][:1]}
    held = stages.data["stages"]
    alone = [k for k, v in held.items() if k.startswith("train ") and "wall" not in k
             and not v.get("parallel")]  # fmt: skip
    for name in alone:
        del held[name]  # an earlier run's one at a time: its times are not lanes' times
    if "merged" not in held.get("eval", {"merged": True}):
        del held["eval"]  # the one evaluation of an earlier run, not a merge
    vae_job = "diffusion" in chosen or any(shares.values())  # the VAE the VM runs share
    jobs = [VAE_JOB] if vae_job else []
    jobs += [*chosen, *(f"eval {m}" for m in chosen)]
    jobs += [SAMPLERS_JOB] if with_samplers else []
    jobs.sort(key=lambda j: WORK_ORDER.index(j) if j in WORK_ORDER else len(WORK_ORDER))
    models = {j: "diffusion" if j in (VAE_JOB, SAMPLERS_JOB) else j.removeprefix("eval ")
              for j in jobs}  # fmt: skip
    evaluation: dict[str, dict[str, Any]] = {j: {} for j in jobs}
    after: list[list[int]] = []
    for job in jobs:
        model = models[job]
        if job == SAMPLERS_JOB:
            evaluation[job] = {"name": "eval_samplers", **_sampler_settings(size)}
        elif job.startswith("eval "):
            evaluation[job] = {
                "name": f"{EVAL_PARTS}/{model}", "past_steps": past,
                "plots": model in pictured, **_eval_settings(size),
            }  # fmt: skip
        if evaluation[job]:
            after.append([jobs.index(model)])  # its run
        elif (model == "diffusion" and job != VAE_JOB) or shares.get(model, False):
            after.append([jobs.index(VAE_JOB)])
        else:
            after.append([])
    _echo(
        f"    {len(jobs)} jobs, {workers} at a time, {threads} torch thread(s) each: the runs "
        "on the diffusion run's VAE once it is done, each evaluation once its run is"
    )
    t0 = time.perf_counter()
    results = map_in_processes(
        _job,
        [(out, size, dataset, threads, j, models[j], evaluation[j]) for j in jobs],
        workers,
        "egonav_model.train",
        _failed_job(jobs),
        fork_ok=False,
        after=after,
    )
    stage_of = {j: j if evaluation[j] else f"train {models[j]}" for j in jobs}  # VAE: its run's
    errors = [f"{j}: {r['error']}" for j, r in zip(jobs, results, strict=True) if "error" in r]
    failed = {stage_of[j] for j, r in zip(jobs, results, strict=True) if "error" in r}
    seconds: dict[str, float] = {}
    did: dict[str, bool] = {}  # whether it did any work now (trained a step, evaluated)
    for job, r in zip(jobs, results, strict=True):
        stage = stage_of[job]
        if stage in failed:
            continue
        seconds[stage] = seconds.get(stage, 0.0) + r["seconds"]
        did[stage] = did.get(stage, False) or bool(r["worked"])
    for stage, s in seconds.items():
        stages.done(stage, not did[stage], seconds=s, threads=threads, parallel=True)
    if errors:
        raise EgonavModelError(
            "a job failed (what finished is kept; run the bench again to go on): "
            + "; ".join(errors)
        )
    stages.data["stages"].pop("train (wall)", None)  # an older bench's name
    stages.done(
        "train and eval (wall)", not any(did.values()), seconds=time.perf_counter() - t0,
        workers=workers,
    )  # fmt: skip
    t = time.perf_counter()
    _echo("[5/5] egonav-eval --merge")
    merged = out / "eval"
    (merged / "stamp.json").unlink(missing_ok=True)  # a merge, not one evaluation's folder
    table = merge_evaluations([out / EVAL_PARTS / m for m in chosen], merged)
    stages.done("eval", not any(did.values()), seconds=time.perf_counter() - t, merged=len(chosen))
    samplers = None
    if with_samplers:
        samplers = json.loads((out / "eval_samplers" / "metrics.json").read_text())
    return table, samplers


def _evaluate(
    out: Path, name: str, runs: list[Path], dataset: Path, progress: bool, **kw: Any
) -> tuple[dict[str, Any], bool]:
    """One evaluation, kept when its models and settings have not changed since; returns its
    summary and whether it was kept."""
    from egonav_model.evaluate import EvalRequest, evaluate

    folder = out / name
    stamp = {
        "models": {str(r): _checkpoint_id(r / "model" / "best.safetensors") for r in runs},
        "dataset": str(dataset),
        **{k: list(v) if isinstance(v, tuple) else v for k, v in kw.items()},
    }
    marker = folder / "stamp.json"
    if marker.exists() and json.loads(marker.read_text()) == stamp:
        _echo(f"      {folder}: kept (same models and settings)")
        return dict(json.loads((folder / "metrics.json").read_text())), True
    req = EvalRequest(
        tuple(str(r) for r in runs), (str(dataset),), str(folder), progress=progress, **kw
    )
    result = evaluate(req)
    from egonav_data import write_json_atomic

    write_json_atomic(marker, stamp)
    return result.summary, False


ABLATIONS = ("no_attention", "rgbd_only", "no_vm_prediction", "markov_past", "traj_only")
LOWER_BETTER = ("best_of_1", "best_of_15", "min_fde_15")


def paper_checks(
    table: dict[str, Any], samplers: dict[str, Any] | None
) -> list[tuple[str, str, bool]]:
    """The evaluation issue's expectations, each checked on the bench's numbers: (claim, what
    we measured, whether it holds). A claim whose models were not run is left out."""
    m = table["models"]
    out: list[tuple[str, str, bool]] = []

    def has(*names: str) -> bool:
        return all(n in m for n in names)

    def worse(a: str, b: str, key: str) -> bool:
        """a worse than b on key."""
        va, vb = m[a][key], m[b][key]
        return bool(va > vb) if key in LOWER_BETTER else bool(va < vb)

    if has("diffusion", "lstm", "cxa"):
        for key, label, unit in (("collision_free", "CFS", ""), ("best_of_1", "best of 1", " m")):
            got = " > ".join(
                f"{n} {m[n][key]:.{3 if unit else 1}f}{unit}"
                for n in sorted(("diffusion", "lstm", "cxa"), key=lambda n: _rank(m[n], key))
            )
            holds = worse("lstm", "diffusion", key) and worse("cxa", "lstm", key)
            out.append((f"{label}: diffusion above LSTM-VAE above CXA", got, holds))
        b15 = m["diffusion"]["best_of_15"]
        rest = min(m["lstm"]["best_of_15"], m["cxa"]["best_of_15"])
        out.append((
            "best of 15: diffusion far ahead (here: 20% or more below both baselines)",
            f"{b15:.3f} m against {rest:.3f} m",
            bool(b15 <= 0.8 * rest),
        ))  # fmt: skip
    if "diffusion" in m:
        for name in ABLATIONS:
            if name not in m:
                continue
            keys = ("collision_free", *LOWER_BETTER)
            below = [k for k in keys if worse(name, "diffusion", k)]
            out.append((
                f"{name} below the full model on at least one metric",
                ", ".join(below) or "above or level on every metric",
                bool(below),
            ))  # fmt: skip
    s = (samplers or {}).get("models", {})
    hyb, ddpm, ddim = s.get("diffusion/hybrid"), s.get("diffusion/ddpm"), s.get("diffusion/ddim")
    if hyb and ddpm:
        gap = hyb["collision_free"] - ddpm["collision_free"]
        out.append((
            "hybrid within 1 CFS point of 1000-step DDPM",
            f"{hyb['collision_free']:.1f} against {ddpm['collision_free']:.1f} ({gap:+.1f})",
            bool(abs(gap) <= 1.0),
        ))  # fmt: skip
    if hyb and ddim:
        out.append((
            "DDIM alone below the hybrid on CFS",
            f"{ddim['collision_free']:.1f} against {hyb['collision_free']:.1f}",
            bool(ddim["collision_free"] < hyb["collision_free"]),
        ))  # fmt: skip
    if has("diffusion", "ground_truth"):
        cfs, truth = m["diffusion"]["collision_free"], m["ground_truth"]["collision_free"]
        out.append((
            "target: diffusion CFS at least 0.95 of the ground truth's",
            f"{cfs:.1f} against {truth:.1f} ({cfs / truth:.3f})",
            bool(cfs >= 0.95 * truth),
        ))  # fmt: skip
    if has("diffusion", "cv"):
        b15, cv1 = m["diffusion"]["best_of_15"], m["cv"]["best_of_1"]
        out.append((
            "target: best of 15 at most half of constant velocity's best of 1",
            f"{b15:.3f} m against {0.5 * cv1:.3f} m",
            bool(b15 <= 0.5 * cv1),
        ))  # fmt: skip
    forks = m.get("diffusion", {}).get("forks")
    if forks:
        out.append((
            "target: the branch taken covered at 90% or more of fork windows",
            f"{forks['covers_taken']:.0%} of {forks['windows']}",
            bool(forks["covers_taken"] >= 0.9),
        ))  # fmt: skip
    return out


def _rank(row: dict[str, Any], key: str) -> float:
    """Sort key, best first."""
    return float(row[key]) if key in LOWER_BETTER else -float(row[key])


STAGE_ORDER = (
    "synth",
    "ingest",
    "build_vm",
    *(f"train {m}" for m in MODELS),
    *(f"eval {m}" for m in MODELS),
    SAMPLERS_JOB,
    "train (wall)",
    "train and eval (wall)",
    "eval",
)


def _stage_label(name: str, figures: dict[str, Any]) -> str:
    if figures.get("merged"):
        return f"{name} ({figures['merged']} evaluations merged)"
    if figures.get("parallel"):
        return f"{name} (side by side, {figures.get('threads', 1)} thread(s))"
    return name


def _total_seconds(stages: dict[str, Any]) -> float:
    """The bench's time: every stage once, runs trained side by side by their wall time."""
    return float(sum(v.get("seconds", 0) for v in stages.values() if not v.get("parallel")))


def _stage_order(name: str) -> int:
    """A stage's place in the pipeline (bench.json keeps its keys sorted by name)."""
    return STAGE_ORDER.index(name) if name in STAGE_ORDER else len(STAGE_ORDER)


def checks_table(checks: list[tuple[str, str, bool]]) -> str:
    lines = ["| expected | measured | holds |", "|---|---|---|"]
    lines += [f"| {c} | {g} | {'yes' if h else '**no**'} |" for c, g, h in checks]
    return "\n".join(lines)


def _results_md(out: Path, size: BenchSize, table: dict[str, Any],
                samplers: dict[str, Any] | None, stages: dict[str, Any],
                command: str) -> Path:  # fmt: skip
    from egonav_data import atomic_path
    from egonav_model.evaluate import forks_table, markdown_table

    lanes = [v for k, v in stages.items() if k.startswith("eval ") and v.get("parallel")]
    lines = [
        f"# Synthetic benchmark ({size.name})",
        "",
        "Made by:",
        "",
        "```",
        command,
        "```",
        "",
        f"Recordings (count x seconds): {size.recordings}, {size.resolution[0]}x"
        f"{size.resolution[1]} RGB-D; config `{size.config}`; VAE {size.vae_steps} steps; "
        f"model steps {size.steps}.",
        "",
        f"## All models ({table['windows']} test windows, every {table['stride_steps']} steps, "
        f"{table['n_samples']} samples)",
        "",
        markdown_table(table),
        "",
        *(
            [
                "traj/s: each model's evaluation sampled in a worker of "
                f"{lanes[0].get('threads', 1)} torch thread(s), beside another job.",
                "",
            ]
            if lanes
            else []
        ),
        "## At forks",
        "",
        forks_table(table),
        "",
        *(
            [
                f"## Samplers of the diffusion model ({samplers['windows']} windows)",
                "",
                markdown_table(samplers),
                "",
            ]
            if samplers is not None
            else []
        ),
        "## The paper's ordering and our targets",
        "",
        "The targets are those set for the `full` size; a smaller size trains too little to "
        "meet them (docs/results.md).",
        "",
        checks_table(paper_checks(table, samplers)),
        "",
        "## Pictures",
        "",
        "![samples](eval/samples.png)",
        "",
        "![future panoramas](eval/future_panoramas.png)",
        "",
        "![curves](eval/curves.png)",
        "",
        "## Stage times",
        "",
        "| stage | seconds |",
        "|---|---|",
        *(
            f"| {_stage_label(k, stages[k])} | {stages[k].get('seconds', 0):.0f} |"
            for k in sorted(stages, key=_stage_order)
        ),
        f"| total | {_total_seconds(stages):.0f} |",
        "",
        "A stage a re-run found done keeps the time of the run that did it. Jobs run side by "
        "side (trainings and evaluations) count once, in the wall time, in the total.",
        "",
    ]
    path = out / "results.md"
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines))
    return path


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def main() -> None:
    """End-to-end benchmarks."""


@main.command("synthetic")
@click.option("-o", "--output", "out", required=True, type=click.Path(path_type=Path))
@click.option("--size", type=click.Choice(sorted(SIZES)), default="small", show_default=True)
@click.option("--workers", type=int, default=1, show_default=True,
              help="Processes for the recordings, ingest, build-vm and training (runs "
                   "N at a time, each with cores / N torch threads).")  # fmt: skip
@click.option(
    "--models",
    default=",".join(MODELS),
    show_default=True,
    help="Comma-separated models to train and evaluate.",
)
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def synthetic(out: Path, size: str, workers: int, models: str, quiet: bool) -> None:
    """Synthetic train / val / test scenes -> ingest -> build-vm -> VAE -> every model ->
    evaluation -> OUT/results.md. Started again, it redoes nothing finished."""
    chosen = [m.strip() for m in models.split(",") if m.strip()]
    unknown = [m for m in chosen if m not in MODELS]
    if unknown:
        raise click.BadParameter(
            f"unknown model(s) {', '.join(unknown)}; choose from {', '.join(MODELS)}",
            param_hint="--models",
        )
    if any(m not in OWN_VAE for m in chosen) and "diffusion" not in chosen:
        chosen.insert(0, "diffusion")  # its VAE is the one the others share
    spec = SIZES[size]
    command = f"egonav-bench synthetic -o {out} --size {size} --workers {workers}"
    if models != ",".join(MODELS):
        command += f" --models {models}"
    run_synthetic(out, spec, chosen, workers, not quiet and sys.stderr.isatty(), command)


def run_synthetic(
    out: Path, spec: BenchSize, chosen: list[str], workers: int, progress: bool, command: str
) -> tuple[dict[str, Any], Path]:
    """The bench's stages (see the module docstring); returns the table and results.md."""
    from egonav_data.config import IngestConfig
    from egonav_data.pipeline.build_vm import VmConfig, build_vm
    from egonav_data.pipeline.ingest import ingest
    from egonav_model.evaluate import markdown_table

    out.mkdir(parents=True, exist_ok=True)
    stages = _Stages(out, spec)
    t = time.perf_counter()
    _echo(f"[1/5] synthetic recordings ({spec.name}) -> {out / 'recordings'}")
    recs, made = _recordings(out, spec, workers)
    stages.done("synth", made == 0, seconds=time.perf_counter() - t, recordings=len(recs))
    t = time.perf_counter()
    dataset = out / "dataset"
    _echo(f"[2/5] egonav-ingest -> {dataset}")
    report = ingest(recs, dataset, IngestConfig(**spec.ingest), workers=workers, progress=progress)
    if not report.ok:
        _echo(report.summary())
        sys.exit(EXIT_FAILED)
    nothing_new = all(r.status == "skipped" for r in report.recordings)
    stages.done("ingest", nothing_new, seconds=time.perf_counter() - t)
    t = time.perf_counter()
    _echo(f"[3/5] egonav-build-vm {dataset} --segmenter groundtruth")
    vm = build_vm(dataset, VmConfig(segmenter="groundtruth"), workers=workers, progress=progress)
    if not vm.ok:
        _echo(vm.summary())
        sys.exit(EXIT_FAILED)
    nothing_new = all(r.status != "done" for r in vm.recordings)
    stages.done("build_vm", nothing_new, seconds=time.perf_counter() - t)
    _echo(f"[4/5] egonav-train: {', '.join(chosen)} (config {spec.config})")
    table, samplers = _train_and_evaluate(out, spec, chosen, dataset, workers, progress, stages)
    path = _results_md(out, spec, table, samplers, stages.data["stages"], command)
    _echo(markdown_table(table))
    _echo(f"results: {path}")
    return table, path


def _register_ethucy() -> None:
    from .bench_ethucy import ethucy

    main.add_command(ethucy)


_register_ethucy()

if __name__ == "__main__":
    main()
