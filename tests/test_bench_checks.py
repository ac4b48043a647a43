"""The bench's check of the paper's ordering and the targets (cli/bench.py `paper_checks`), on
tables made by hand: which claims hold, with lower-is-better metrics compared the right way."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from egonav_cli.bench import checks_table, paper_checks


def row(cfs: float, b1: float, b15: float, fde: float, **extra: Any) -> dict[str, Any]:
    return {"collision_free": cfs, "best_of_1": b1, "best_of_15": b15, "min_fde_15": fde, **extra}


def paper_like() -> dict[str, Any]:
    return {
        "models": {
            "diffusion": row(97.0, 0.60, 0.30, 0.50, forks={"covers_taken": 0.92, "windows": 50}),
            "no_attention": row(96.0, 0.58, 0.29, 0.49),  # worse on CFS only
            "traj_only": row(97.5, 0.55, 0.28, 0.45),  # better on every metric
            "lstm": row(90.0, 0.70, 0.45, 0.90),
            "cxa": row(85.0, 0.80, 0.80, 1.20),
            "cv": row(96.0, 0.75, 0.75, 1.80),
            "ground_truth": {"collision_free": 99.0},
        }
    }


def test_the_paper_ordering_and_the_targets_hold_where_the_numbers_say_so() -> None:
    samplers = {
        "models": {
            "diffusion/hybrid": row(97.0, 0.6, 0.3, 0.5),
            "diffusion/ddpm": row(97.8, 0.6, 0.3, 0.5),
            "diffusion/ddim": row(95.0, 0.6, 0.3, 0.5),
        }
    }
    got = {claim: holds for claim, _, holds in paper_checks(paper_like(), samplers)}
    assert got["CFS: diffusion above LSTM-VAE above CXA"]
    assert got["best of 1: diffusion above LSTM-VAE above CXA"]
    assert got["best of 15: diffusion far ahead (here: 20% or more below both baselines)"]
    assert got["no_attention below the full model on at least one metric"]
    assert not got["traj_only below the full model on at least one metric"]
    assert got["hybrid within 1 CFS point of 1000-step DDPM"]  # 0.8 apart
    assert got["DDIM alone below the hybrid on CFS"]
    assert got["target: diffusion CFS at least 0.95 of the ground truth's"]
    assert got["target: best of 15 at most half of constant velocity's best of 1"]  # 0.30 <= 0.375
    assert got["target: the branch taken covered at 90% or more of fork windows"]
    text = checks_table(paper_checks(paper_like(), samplers))
    assert "| traj_only below the full model on at least one metric | above or level" in text
    assert text.count("**no**") == 1


def test_a_reversed_ordering_and_missed_targets_do_not_hold() -> None:
    t = paper_like()
    m = t["models"]
    m["lstm"]["best_of_1"] = 0.55  # LSTM-VAE ahead of diffusion on best of 1 (lower is better)
    m["cxa"]["best_of_15"] = 0.34  # diffusion only 12% below CXA
    m["diffusion"]["best_of_15"] = 0.30
    m["cv"]["best_of_1"] = 0.55  # half is 0.275 < 0.30
    m["diffusion"]["forks"]["covers_taken"] = 0.57
    m["ground_truth"]["collision_free"] = 102.5  # 97 / 102.5 < 0.95
    samplers = {"models": {"diffusion/hybrid": row(97.0, 0.6, 0.3, 0.5),
                           "diffusion/ddpm": row(98.5, 0.6, 0.3, 0.5)}}  # fmt: skip
    got = {c: h for c, _, h in paper_checks(t, samplers)}
    assert got["CFS: diffusion above LSTM-VAE above CXA"]
    assert not got["best of 1: diffusion above LSTM-VAE above CXA"]
    assert not got["best of 15: diffusion far ahead (here: 20% or more below both baselines)"]
    assert not got["hybrid within 1 CFS point of 1000-step DDPM"]  # 1.5 apart
    assert "DDIM alone below the hybrid on CFS" not in got  # DDIM not run: no claim
    assert not got["target: diffusion CFS at least 0.95 of the ground truth's"]
    assert not got["target: best of 15 at most half of constant velocity's best of 1"]
    assert not got["target: the branch taken covered at 90% or more of fork windows"]
    measured = {c: g for c, g, _ in paper_checks(t, samplers)}
    assert measured["best of 1: diffusion above LSTM-VAE above CXA"].startswith("lstm 0.550 m")


def test_a_checkpoint_saved_again_keeps_its_id_and_new_weights_change_it(tmp_path: Path) -> None:
    """The bench keeps an evaluation while its checkpoints' ids are unchanged. The constant
    velocity run is saved again at every bench run, and safetensors writes the metadata keys
    in no fixed order, so the file's bytes are no id (its sha changed from save to save)."""
    import torch
    from egonav_cli.bench import _checkpoint_id

    from egonav_model.checkpoint import save_checkpoint
    from egonav_model.config import named_config

    cfg = named_config("tiny")
    weights = {"w": torch.arange(6.0).reshape(2, 3)}
    meta = {f"key{i}": i for i in range(12)}  # many keys: their order varies between saves
    ids = set()
    for _ in range(4):
        save_checkpoint(tmp_path / "a.safetensors", kind="cv", config=cfg, model=weights,
                        extra=meta)  # fmt: skip
        ids.add(_checkpoint_id(tmp_path / "a.safetensors"))
    assert len(ids) == 1
    save_checkpoint(tmp_path / "a.safetensors", kind="cv", config=cfg,
                    model={"w": weights["w"] + 1e-3}, extra=meta)  # fmt: skip
    assert _checkpoint_id(tmp_path / "a.safetensors") not in ids
    assert _checkpoint_id(tmp_path / "missing.safetensors") == ""
