"""Training speed on 2 CPU threads: VAE panoramas/s and diffusion windows/s at a config's size
(`cpu` by default), and how much of a step the data takes.

Makes (or reuses) a synthetic dataset with its visual memory in bench_out/train/, then times
`--steps` optimiser steps of each stage as `egonav-train` runs them (batches drawn as the
trainer draws them, latents from the cache), after `--warmup` steps. Figures are medians of
the per-step times; from them, the minutes the config's own step counts take at these rates
(`vae.max_steps` x `vae.batch_size` panoramas, `train.max_steps` x `train.batch_size` windows;
validation, checkpoints and the latent cache not counted). Target (issue 9): the `cpu` config's
two stages in at most 30 minutes together on 2 threads.

    .venv/bin/python benchmarks/bench_train.py [--config cpu] [--steps 20] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _dataset(folder: Path) -> Path:
    from egonav_data import ingest
    from egonav_data.pipeline.build_vm import VmConfig, build_vm
    from egonav_data.synth import SynthConfig, write_synthetic_recording

    ds = folder / "ds"
    if (ds / "vm").is_dir():
        return ds
    folder.mkdir(parents=True, exist_ok=True)
    recs = []
    for split, seed in (("train", 1), ("val", 2)):
        rec = folder / f"{split}.mcap"
        if not rec.exists():
            cfg = SynthConfig(duration_s=30.0, width=212, height=120, seed=seed, split=split)
            write_synthetic_recording(rec, cfg)
        recs.append(rec)
    assert ingest(recs, ds).ok
    assert build_vm(ds, VmConfig(segmenter="groundtruth")).ok
    return ds


def _timed_steps(
    data: Callable[[int], Any],
    loss: Callable[[Any], Any],
    opt: Any,
    warmup: int,
    steps: int,
) -> tuple[float, float]:
    """Optimiser steps as the trainer takes them: the median seconds a step (data, forward,
    backward, update) after `warmup` steps, and the median share of it the data took."""
    step_s, data_s = [], []
    for step in range(warmup + steps):
        t0 = time.perf_counter()
        batch = data(step)
        t1 = time.perf_counter()
        value = loss(batch)
        opt.zero_grad()
        value.backward()
        opt.step()
        if step >= warmup:
            step_s.append(time.perf_counter() - t0)
            data_s.append(t1 - t0)
    step_t = statistics.median(step_s)
    return step_t, statistics.median(data_s) / step_t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    from egonav_data import DatasetReader
    from egonav_model.config import load_config
    from egonav_model.diffusion import TrajectoryDiffusion
    from egonav_model.train import (
        _draws,
        _PanoramaBatches,
        _Ranks,
        fit_normalizers,
        model_inputs,
    )
    from egonav_model.vae import PanoramaVAE
    from egonav_model.windows import Windows, WindowSpec

    cfg = load_config(args.config)
    reader = DatasetReader(_dataset(ROOT / "bench_out/train"))
    spec = WindowSpec.from_config(cfg)
    train_w = Windows([reader], spec, "train")
    out: dict[str, float | str] = {"config": args.config, "threads": args.threads}

    # the VAE stage, as the trainer runs it: panoramas decoded once into memory (the default
    # where they fit), then decoded a batch at a time, train.num_workers batches ahead
    vae = PanoramaVAE(cfg)
    opt = torch.optim.AdamW(vae.parameters(), lr=cfg.vae.lr)
    for label, cache_mb in (("", 4096), ("_decoded", 0)):
        t_cache = time.perf_counter()
        batches = _PanoramaBatches(
            train_w, cfg.vae.batch_size, 0, _Ranks(), cache_mb, cfg.train.num_workers
        )
        if cache_mb:
            out["vae_cache_seconds"] = round(time.perf_counter() - t_cache, 2)
        step_t, data_share = _timed_steps(
            batches.get,
            lambda panos: vae.loss(torch.from_numpy(panos)).total,  # from_numpy: a view
            opt,
            args.warmup,
            args.steps,
        )
        batches.close()
        out[f"vae_panoramas_per_s{label}"] = round(cfg.vae.batch_size / step_t, 1)
        out[f"vae_data_share{label}"] = round(data_share, 3)
    out["vae_parameters"] = sum(p.numel() for p in vae.parameters())

    # the diffusion stage, on latents of this (untrained) VAE
    from egonav_model.train import _encoder
    from egonav_model.windows import LatentCache

    cache = LatentCache(
        ROOT / "bench_out/train/latents",
        "bench" * 13,
        _encoder(vae.eval(), torch.device("cpu")),
        cfg.latent_dim,
    )
    t0 = time.perf_counter()
    train_w = Windows(
        [reader], spec, "train", latents=cache, mirrored_latents=cfg.train.mirror_augment
    )
    out["latent_cache_s"] = round(time.perf_counter() - t0, 2)
    norms = fit_normalizers(train_w, cfg)
    model = TrajectoryDiffusion(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr)
    from egonav_model.train import _ModelLoss

    loss_m = _ModelLoss(model)
    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    b = cfg.train.batch_size
    cpu = torch.device("cpu")
    step_t, data_share = _timed_steps(
        lambda step: model_inputs(train_w.batch(rng.integers(0, len(train_w), b)), cfg, norms, cpu),
        lambda inputs: loss_m(*inputs, _draws(model, b, gen, _Ranks(), cpu, 0.0)),
        opt,
        args.warmup,
        args.steps,
    )
    out["diffusion_windows_per_s"] = round(b / step_t, 1)
    out["diffusion_data_share"] = round(data_share, 3)
    out["diffusion_parameters"] = sum(p.numel() for p in model.parameters())
    vae_min = cfg.vae.max_steps * cfg.vae.batch_size / float(out["vae_panoramas_per_s"]) / 60
    model_min = cfg.train.max_steps * b / float(out["diffusion_windows_per_s"]) / 60
    out["vae_expected_minutes"] = round(vae_min, 1)
    out["diffusion_expected_minutes"] = round(model_min, 1)
    print(
        f"{args.config} on {args.threads} threads: VAE {out['vae_panoramas_per_s']} "
        f"panoramas/s (data {100 * float(out['vae_data_share']):.1f}% of a step; decoded a "
        f"batch at a time {out['vae_panoramas_per_s_decoded']}/s, data "
        f"{100 * float(out['vae_data_share_decoded']):.1f}%; the cache took "
        f"{out['vae_cache_seconds']} s), diffusion "
        f"{out['diffusion_windows_per_s']} windows/s (data "
        f"{100 * float(out['diffusion_data_share']):.1f}%), latent cache "
        f"{out['latent_cache_s']} s for {len(train_w)} windows' recordings"
    )
    print(
        f"expected training time at these rates: VAE {cfg.vae.max_steps} steps x "
        f"{cfg.vae.batch_size} = {vae_min:.1f} min, diffusion {cfg.train.max_steps} steps x {b} "
        f"= {model_min:.1f} min, {vae_min + model_min:.1f} min in all"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
