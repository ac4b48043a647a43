"""Sampler speed on 2 CPU threads, `cpu` config, random weights: 15-sample hybrid (20 DDIM +
5 DDPM) latency and trajectories/s, 1000-step DDPM, their ratio, and where the time goes.

Targets (issue 9): at least 50 trajectories/s with the hybrid, at least 33x faster than
1000-step DDPM. Figures are medians over repeats. The machine should be otherwise idle (a
second busy process on 2 cores makes OpenMP threads wait on each other).

    .venv/bin/python benchmarks/bench_sampler.py [--threads 2] [--repeats 7] [--json out.json]
    .venv/bin/python benchmarks/bench_sampler.py --profile 15    # also the top ops of a call
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch

from egonav_model.config import load_config
from egonav_model.diffusion import TrajectoryDiffusion


def timed(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--ddpm-repeats", type=int, default=1)
    ap.add_argument("--guidance", type=float, default=None, help="default: the config's")
    ap.add_argument("--json", type=Path)
    ap.add_argument(
        "--profile", type=int, default=0, metavar="N", help="print the N top ops of 3 hybrid calls"
    )
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = load_config(args.config)
    model = TrajectoryDiffusion(cfg).eval()
    params = sum(p.numel() for p in model.parameters())
    n = args.samples
    past = torch.randn(1, cfg.past_steps, cfg.state_dim)
    latent = torch.randn(1, cfg.latent_dim) if cfg.use_panorama else None
    scale = cfg.diffusion.guidance_scale if args.guidance is None else args.guidance
    batch = n * (1 if scale == 1.0 else 2)

    def hybrid() -> None:
        model.sample(past, latent, n, "hybrid", guidance_scale=scale)

    def ddpm() -> None:
        model.sample(past, latent, n, "ddpm", guidance_scale=scale)

    hybrid()  # warm-up
    t_hybrid = timed(hybrid, args.repeats)
    t_ddpm = timed(ddpm, args.ddpm_repeats)
    # where the time goes: one UNet forward of the sampling batch as the loop runs it (its
    # block conditions computed beforehand, once a call), and the sampler steps
    x = torch.randn(batch, cfg.future_steps, cfg.target_channels)
    p = past.repeat(batch, 1, 1)
    lat = latent.repeat(batch, 1) if latent is not None else None
    with torch.inference_mode():
        cond = next(model.step_conditions([500], past, latent, n, scale))
        t_fwd = timed(lambda: model.unet(x, 500, p, lat, condition=cond), 30)
    sampler = model.sampler("hybrid")
    eps = torch.randn(n, cfg.future_steps, cfg.target_channels)
    xs = torch.randn_like(eps)
    t_steps = timed(lambda: [sampler.step(eps, t, xs, None) for t in sampler.timesteps], 10)
    steps = len(sampler.timesteps)
    result = {
        "config": cfg.name,
        "parameters": params,
        "threads": args.threads,
        "samples": n,
        "guidance_scale": scale,
        "unet_batch": batch,
        "hybrid_steps": steps,
        "hybrid_latency_s": t_hybrid,
        "hybrid_trajectories_per_s": n / t_hybrid,
        "ddpm_1000_latency_s": t_ddpm,
        "ddpm_trajectories_per_s": n / t_ddpm,
        "speedup_vs_ddpm": t_ddpm / t_hybrid,
        "unet_forward_ms": t_fwd * 1e3,
        "unet_share_of_hybrid": steps * t_fwd / t_hybrid,
        "sampler_steps_ms": t_steps * 1e3,
        "load_average_1min": os.getloadavg()[0],
    }
    print(f"config {cfg.name}: {params / 1e6:.2f} M parameters, {args.threads} threads")
    print(
        f"hybrid 20+5, {n} samples (UNet batch {batch}): {t_hybrid * 1e3:.0f} ms, "
        f"{n / t_hybrid:.1f} trajectories/s (target >= 50)"
    )
    print(f"DDPM 1000 steps: {t_ddpm:.2f} s, {n / t_ddpm:.2f} trajectories/s")
    print(f"speed-up hybrid vs DDPM: {t_ddpm / t_hybrid:.1f}x (target >= 33x)")
    print(
        f"where the time goes: {steps} UNet forwards x {t_fwd * 1e3:.2f} ms = "
        f"{steps * t_fwd * 1e3:.0f} ms ({100 * steps * t_fwd / t_hybrid:.0f}%), sampler "
        f"steps {t_steps * 1e3:.1f} ms, the rest (noise, batching) "
        f"{(t_hybrid - steps * t_fwd - t_steps) * 1e3:.1f} ms"
    )
    print(f"load average (1 min) at the end: {result['load_average_1min']:.2f}")
    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(3):
                hybrid()
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=args.profile))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
