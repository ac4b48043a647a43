"""One ETH/UCY scene, one training setting, several samplers: how a config change moves best-of-20
ADE / FDE, without the whole five-scene bench.

Ingests the scene's Social-GAN splits (as `egonav-bench ethucy` does) into OUT/data/SCENE,
trains the `ethucy` diffusion config with the overrides given (`--set train.max_steps=6000`,
`--set train.mirror_augment=true`, values as JSON) into OUT/runs/SCENE/NAME, then scores
every test window with each sampler setting: best of 20, ADE and FDE as independent minima,
and the FDE of the best-ADE sample, m. The test split is what it scores: settings chosen
with it are chosen on the test data (docs/ethucy.md says which were).

    .venv/bin/python benchmarks/bench_ethucy_trial.py --scene zara1 --name mirror \\
        --set train.mirror_augment=true -o bench_out/ethucy_trial
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLERS: dict[str, dict[str, Any]] = {
    "ddim10": {"sampler": "ddim", "steps": 10},
    "ddim20": {"sampler": "ddim", "steps": 20},
    "hybrid10+5": {"sampler": "hybrid", "steps": 10, "ddpm_steps": 5},
}


def _overrides(pairs: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or "." not in key:
            raise SystemExit(f"--set wants SECTION.FIELD=VALUE, got {pair!r}")
        section, name = key.split(".", 1)
        out.setdefault(section, {})[name] = json.loads(value)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="zara1")
    ap.add_argument("--name", default="base", help="the run's name under OUT/runs/SCENE")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=JSON")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared/data/real/ethucy")
    ap.add_argument("--samplers", default=",".join(SAMPLERS))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("-o", "--out", type=Path, default=ROOT / "bench_out/ethucy_trial")
    args = ap.parse_args()
    import torch

    from egonav_model import ethucy
    from egonav_model.config import load_config
    from egonav_model.predictor import Predictor
    from egonav_model.train import TrainRequest, train

    torch.set_num_threads(args.threads)
    data = args.out / "data" / args.scene
    ethucy.ingest_scene(args.data, args.scene, data)
    cfg = load_config("ethucy", variant="traj_only")
    if args.set:
        cfg = cfg.override(_overrides(args.set))
    run = args.out / "runs" / args.scene / args.name
    t = time.perf_counter()
    train(TrainRequest((str(data),), str(run), cfg, seed=0, device="cpu"))
    result: dict[str, Any] = {
        "scene": args.scene,
        "name": args.name,
        "overrides": args.set,
        "train_seconds": round(time.perf_counter() - t, 1),
    }
    test = ethucy.scene_windows(data, cfg, "test")
    batch = test.batch(np.arange(len(test)))
    truth = batch["future"][..., :2]
    pred = Predictor.from_checkpoint(run)
    for name in args.samplers.split(","):
        t = time.perf_counter()
        gen = torch.Generator().manual_seed(0)
        parts = []
        for s in range(0, len(test), 512):
            states, _ = pred.sample_ego(
                batch["past"][s : s + 512], None, ethucy.N_SAMPLES, generator=gen, **SAMPLERS[name]
            )
            parts.append(states[..., :2])
        score = ethucy.score_samples(np.concatenate(parts), truth).as_dict()
        score["seconds"] = round(time.perf_counter() - t, 1)
        result[name] = score
        print(
            f"{args.scene} {args.name} {name}: ADE {score['ade']:.4f} FDE {score['fde']:.4f} "
            f"(best-ADE sample's FDE {score['fde_joint']:.4f}), {len(test)} windows",
            flush=True,
        )
    path = args.out / f"{args.scene}_{args.name}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
