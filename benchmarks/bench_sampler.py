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
from egonav_model.diffusion import TrajectoryDiffusion, guidance_per_step


def timed(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _forward_s(model, cfg, past, latent, n: int, rows: int, scale: float) -> float:  # type: ignore[no-untyped-def]
    """One UNet forward of `rows` sampling rows (n samples, x 2 with guidance), its block
    conditions computed beforehand as the sampling loop has them."""
    x = torch.randn(rows, cfg.future_steps, cfg.target_channels)
    p = past.repeat(rows, 1, 1)
    lat = latent.repeat(rows, 1) if latent is not None else None
    keep = None if rows == n else torch.arange(rows) < n
    with torch.inference_mode():
        cond = next(model.step_conditions([500], past, latent, n, scale))
        return timed(lambda: model.unet(x, 500, p, lat, keep, condition=cond), 30)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--samples", type=int, default=15)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--ddpm-repeats", type=int, default=1)
    ap.add_argument("--guidance", type=float, default=None, help="default: the config's")
    ap.add_argument(
        "--guidance-from-t", type=int, default=None, help="guided steps t >= it; the config's"
    )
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
    d = cfg.diffusion
    from_t = d.guidance_from_t if args.guidance_from_t is None else args.guidance_from_t
    sampler = model.sampler("hybrid")
    scales = guidance_per_step(sampler.timesteps, scale, from_t)
    guided = [g not in (0.0, 1.0) for g in scales]  # the steps of two passes

    def hybrid() -> None:
        model.sample(past, latent, n, "hybrid", guidance_scale=scale, guidance_from_t=from_t)

    def unguided() -> None:
        model.sample(past, latent, n, "hybrid", guidance_scale=1.0)

    def ddpm() -> None:
        model.sample(past, latent, n, "ddpm", guidance_scale=scale, guidance_from_t=from_t)

    hybrid()  # warm-up
    unguided()
    # the default and the one-pass sampler alternate, call by call, so that both see the
    # same machine
    t_hybrid_all, t_unguided_all = [], []
    for _ in range(args.repeats):
        t_hybrid_all.append(timed(hybrid, 1))
        t_unguided_all.append(timed(unguided, 1))
    t_hybrid = statistics.median(t_hybrid_all)
    t_unguided = statistics.median(t_unguided_all)
    t_ddpm = timed(ddpm, args.ddpm_repeats)
    # where the time goes: one UNet forward of each sampling batch as the loop runs it (its
    # block conditions computed beforehand, once a call), and the sampler steps
    fwd = {n: _forward_s(model, cfg, past, latent, n, n, 1.0)}
    if any(guided):
        fwd[2 * n] = _forward_s(model, cfg, past, latent, n, 2 * n, scale)
    t_fwd = sum(fwd[2 * n] if gs else fwd[n] for gs in guided)
    eps = torch.randn(n, cfg.future_steps, cfg.target_channels)
    xs = torch.randn_like(eps)
    t_steps = timed(lambda: [sampler.step(eps, t, xs, None) for t in sampler.timesteps], 10)
    steps = len(sampler.timesteps)
    batch = 2 * n if any(guided) else n
    result = {
        "config": cfg.name,
        "parameters": params,
        "threads": args.threads,
        "samples": n,
        "guidance_scale": scale,
        "guidance_from_t": from_t,
        "guided_steps": sum(guided),
        "unet_batch": batch,
        "hybrid_steps": steps,
        "hybrid_latency_s": t_hybrid,
        "hybrid_trajectories_per_s": n / t_hybrid,
        "hybrid_unguided_latency_s": t_unguided,
        "hybrid_unguided_trajectories_per_s": n / t_unguided,
        "ddpm_1000_latency_s": t_ddpm,
        "ddpm_trajectories_per_s": n / t_ddpm,
        "speedup_vs_ddpm": t_ddpm / t_hybrid,
        "unet_forward_ms": fwd[n] * 1e3,
        "unet_forward_guided_ms": fwd[2 * n] * 1e3 if any(guided) else None,
        "unet_share_of_hybrid": t_fwd / t_hybrid,
        "sampler_steps_ms": t_steps * 1e3,
        "load_average_1min": os.getloadavg()[0],
    }
    print(f"config {cfg.name}: {params / 1e6:.2f} M parameters, {args.threads} threads")
    print(
        f"hybrid 20+5, {n} samples, guidance {scale:g} at {sum(guided)} of {steps} steps: "
        f"{t_hybrid * 1e3:.0f} ms, {n / t_hybrid:.1f} trajectories/s (target >= 50); "
        f"unguided (one pass a step): {t_unguided * 1e3:.0f} ms, {n / t_unguided:.1f}"
    )
    print(f"DDPM 1000 steps: {t_ddpm:.2f} s, {n / t_ddpm:.2f} trajectories/s")
    print(f"speed-up hybrid vs DDPM: {t_ddpm / t_hybrid:.1f}x (target >= 33x)")
    shown = " + ".join(f"batch {k}: {v * 1e3:.2f} ms" for k, v in fwd.items())
    print(
        f"where the time goes: {steps} UNet forwards ({shown}) = {t_fwd * 1e3:.0f} ms "
        f"({100 * t_fwd / t_hybrid:.0f}%), sampler steps {t_steps * 1e3:.1f} ms, the rest "
        f"(noise, batching) {(t_hybrid - t_fwd - t_steps) * 1e3:.1f} ms"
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
