"""The bench with --workers 2: its runs train and are evaluated two jobs at a time in
processes of their own, those on the shared VAE only once the diffusion run has made it, each
evaluation once its run is; the evaluations merge into one table, and the stage times count
the side-by-side jobs once."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from egonav_cli.bench import BenchSize, _config, _total_seconds, run_synthetic

from egonav_model.checkpoint import load_checkpoint


def test_side_by_side_runs_count_once_in_the_total() -> None:
    stages = {
        "synth": {"seconds": 10.0},
        "train a": {"seconds": 30.0, "parallel": True},
        "train b": {"seconds": 25.0, "parallel": True},
        "eval a": {"seconds": 4.0, "parallel": True},
        "train and eval (wall)": {"seconds": 31.0},
        "eval": {"seconds": 5.0, "merged": 2},
    }
    assert _total_seconds(stages) == 46.0  # not 105: the jobs overlapped
    assert _total_seconds({"train a": {"seconds": 3.0}, "eval": {"seconds": 1.0}}) == 4.0


@pytest.mark.slow
def test_bench_trains_and_evaluates_two_jobs_at_a_time_on_the_right_vaes(tmp_path: Path) -> None:
    spec = BenchSize(
        "parallel",
        {"train": (1, 12.0), "test": (1, 12.0)},
        (64, 48),
        "tiny",
        vae_steps=2,
        steps={"default": 2, "cv": 0},
        eval_stride=20,
        sampler_windows=3,
    )
    models = ["diffusion", "no_attention", "rgbd_only", "markov_past", "cv"]
    table, results = run_synthetic(tmp_path, spec, models, 2, False, "test")
    assert list(table["models"]) == [*models, "ground_truth"]
    # each model evaluated on its own, on the windows of the longest past (markov_past's is
    # 3 steps), and merged
    longest = max(_config(spec, m).past_steps for m in models)
    assert longest > _config(spec, "markov_past").past_steps
    for m in models:
        part = json.loads((tmp_path / "eval_parts" / m / "metrics.json").read_text())
        assert part["past_steps"] == longest
        assert part["windows"] == table["windows"] and list(part["models"]) == [m, "ground_truth"]
        assert part["models"][m]["best_of_1"] == table["models"][m]["best_of_1"]
    assert json.loads((tmp_path / "eval" / "metrics.json").read_text()) == table
    assert (tmp_path / "eval" / "samples.png").exists() and (
        tmp_path / "eval" / "curves.png"
    ).exists()
    samplers = json.loads((tmp_path / "eval_samplers" / "metrics.json").read_text())
    assert [n for n in samplers["models"]] == [
        "diffusion/hybrid", "diffusion/ddpm", "diffusion/ddim", "ground_truth"
    ]  # fmt: skip

    def vae_of(model: str) -> str:
        ck = load_checkpoint(tmp_path / "runs" / model / "model" / "best.safetensors")
        return str(ck.extra["vae_sha256"])

    # no_attention waited for the diffusion run's VAE and took it; rgbd_only trained its own
    assert vae_of("no_attention") == vae_of("diffusion") != vae_of("rgbd_only")
    assert not (tmp_path / "runs" / "no_attention" / "vae").exists()

    stages = json.loads((tmp_path / "bench.json").read_text())["stages"]
    threads = max(1, (os.cpu_count() or 1) // 2)
    for m in models:
        for stage in (f"train {m}", f"eval {m}"):
            assert stages[stage]["parallel"] is True and stages[stage]["threads"] == threads
    assert stages["eval samplers"]["parallel"] is True and stages["eval"]["merged"] == 5
    wall = stages["train and eval (wall)"]["seconds"]
    lanes = sum(v["seconds"] for v in stages.values() if v.get("parallel"))
    assert wall < lanes  # two at a time
    text = results.read_text()
    assert f"| total | {_total_seconds(stages):.0f} |" in text
    assert "side by side" in text and "beside another job" in text

    # started again, nothing is trained and the times stay those of the run that did it
    run_synthetic(tmp_path, spec, models, 2, False, "test")
    assert json.loads((tmp_path / "bench.json").read_text())["stages"] == stages

    # started again with one worker: the side-by-side figures go, the evaluation is one
    # again (the merged folder is not taken for it), and the total adds up the stages
    table1, results1 = run_synthetic(tmp_path, spec, models, 1, False, "test")
    after = json.loads((tmp_path / "bench.json").read_text())["stages"]
    assert not any(v.get("parallel") for v in after.values())
    assert not any("wall" in k for k in after) and "merged" not in after["eval"]
    assert "beside another job" not in results1.read_text()
    for m in models:  # the same draws whichever way it was evaluated
        assert table1["models"][m]["best_of_1"] == table["models"][m]["best_of_1"]
