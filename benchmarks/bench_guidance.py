"""Sampling settings of one trained run, scored on a split's windows: how the guidance scale
and the guidance interval move fork coverage, best of 15 and minFDE, without retraining.

Every setting draws 15 samples for the same windows: one every `--stride` steps for best of
1, best of 15 and minFDE, and the fork windows (synthetic recordings, whose sidecar records
the forks and the branch taken) one every `--fork-stride` steps for the share whose samples
follow the branch taken, and every open branch. Score settings on the validation split
(`--split val`, the default), never on the test split the results report.

    .venv/bin/python benchmarks/bench_guidance.py RUN DATASET \\
        --setting '{}' --setting '{"guidance_scale": 0.3, "guidance_from_t": 750}'

A setting is a JSON object of `Predictor.sample_ego` options (sampler, steps, ddpm_steps,
guidance_scale, guidance_from_t); `{}` is the run's own default.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np


class _Draws:
    """One setting's samples, timed: positions (B, 15, F, 3) in E(t) of a batch of windows."""

    def __init__(self, pred: Any, setting: dict[str, Any]) -> None:
        import torch

        self.pred, self.setting = pred, setting
        self.gen = torch.Generator().manual_seed(0)
        self.seconds, self.trajectories = 0.0, 0

    def __call__(self, b: dict[str, Any]) -> np.ndarray:
        t0 = time.perf_counter()
        pano = b["panorama"] if self.pred.config.use_panorama else None
        states, _ = self.pred.sample_ego(b["past"], pano, 15, generator=self.gen, **self.setting)
        self.seconds += time.perf_counter() - t0
        self.trajectories += states.shape[0] * states.shape[1]
        return np.asarray(states[..., :3], np.float64)


def _score_one(
    draw: _Draws, every: Any, forks: list[tuple[int, Any]], ref: Any, batch: int
) -> dict[str, Any]:
    from egonav_model import metrics as M

    taken: list[bool] = []
    every_branch: list[bool] = []
    for s in range(0, len(forks), batch):
        part = forks[s : s + batch]
        q = draw(every.batch([r for r, _ in part]))
        for (_, fw), qi in zip(part, q, strict=True):
            t, a = M.branch_coverage(qi, list(fw.branches), fw.taken)
            taken.append(bool(t))
            every_branch.append(bool(a))
    b1: list[float] = []
    b15: list[float] = []
    fde: list[float] = []
    for s in range(0, len(ref), batch):
        b = ref.batch(np.arange(s, min(s + batch, len(ref))))
        for q, truth in zip(draw(b), b["future"][..., :3], strict=True):
            b1.append(M.best_of_1(q, truth))
            b15.append(M.min_ade(q, truth))
            fde.append(M.min_fde(q, truth))
    return {
        "setting": draw.setting,
        "fork_taken": float(np.mean(taken)) if taken else None,
        "fork_every_branch": float(np.mean(every_branch)) if taken else None,
        "best_of_1": float(np.mean(b1)),
        "best_of_15": float(np.mean(b15)),
        "min_fde_15": float(np.mean(fde)),
        "traj_per_s": draw.trajectories / draw.seconds,
    }


def score(
    run: Path, dataset: Path, split: str, settings: list[dict[str, Any]], stride: int,
    fork_stride: int, batch: int = 16,
) -> list[dict[str, Any]]:  # fmt: skip
    from egonav_data import DatasetReader
    from egonav_model.evaluate import fork_rows
    from egonav_model.predictor import Predictor
    from egonav_model.windows import Windows, WindowSpec, assign_splits

    pred = Predictor.from_checkpoint(run)
    readers = [DatasetReader(dataset)]
    keys = sorted(k for k, s in assign_splits(readers, 0).items() if s == split)
    if not keys:
        raise SystemExit(f"no {split} recordings in {dataset}")
    c = pred.config

    def windows(step: int) -> Any:
        spec = WindowSpec(c.past_steps, c.future_steps, c.rate_hz, step)
        return Windows(readers, spec, recordings=keys, panoramas=c.use_panorama)

    every, ref = windows(1), windows(stride)
    forks, _ = fork_rows(every, fork_stride)
    print(f"{split}: {len(ref)} windows, {len(forks)} fork windows", flush=True)
    out = []
    for setting in settings:
        row = _score_one(_Draws(pred, setting), every, forks, ref, batch)
        print(json.dumps(row), flush=True)
        out.append(row)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("dataset", type=Path)
    ap.add_argument("--split", default="val")
    ap.add_argument("--setting", action="append", default=None, help="JSON sampler options")
    ap.add_argument("--stride", type=int, default=20)
    ap.add_argument("--fork-stride", type=int, default=4)
    ap.add_argument("-o", "--output", type=Path, default=None, help="JSON of the rows")
    args = ap.parse_args()
    settings = [json.loads(s) for s in (args.setting or ["{}"])]
    rows = score(args.run, args.dataset, args.split, settings, args.stride, args.fork_stride)
    if args.output:
        args.output.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
