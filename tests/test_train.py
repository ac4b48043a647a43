"""egonav-train: a run folder that resumes the same loss curve after SIGKILL, refuses another
config, keeps its best checkpoint, and refuses bad input with one line, writing nothing."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from click.testing import CliRunner
from egonav_cli.train import main as train_main

from egonav_data import DatasetReader
from egonav_model.checkpoint import load_checkpoint, load_into
from egonav_model.train import read_log
from egonav_model.vae import PanoramaVAE

from .conftest import SHORT_TOML, copy_dataset


@pytest.fixture()
def short_toml(tmp_path: Path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text(SHORT_TOML)
    return p


def _train(*args: str) -> tuple[int, str]:
    r = CliRunner().invoke(train_main, ["-q", *args])
    return r.exit_code, r.output


def _cmd(ds: Path, run: Path, toml: Path, steps: int) -> list[str]:
    return [
        sys.executable, "-m", "egonav_cli.train", str(ds), "-o", str(run), "--config", str(toml),
        "--model", "traj_only", "--max-steps", str(steps), "--device", "cpu", "-q",
    ]  # fmt: skip


def _kill_past_the_second_checkpoint(
    cmd: list[str], log: Path, env: dict[str, str], timeout_s: float
) -> None:
    """Start a training run and SIGKILL it once its log holds more than 13 rows (past the
    second checkpoint, every 5 steps, and before the end)."""
    proc = subprocess.Popen(cmd, env=env)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if log.exists() and len(log.read_text().splitlines()) > 13:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL


def test_a_killed_run_continues_the_same_loss_curve(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    steps = 30
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    whole = tmp_path / "whole"
    subprocess.run(_cmd(split_dataset, whole, short_toml, steps), check=True, env=env)
    killed = tmp_path / "killed"
    log = killed / "model" / "log.csv"
    _kill_past_the_second_checkpoint(_cmd(split_dataset, killed, short_toml, steps), log, env, 120)
    assert 12 <= len(read_log(log)) < steps, len(read_log(log))
    subprocess.run(_cmd(split_dataset, killed, short_toml, steps), check=True, env=env)
    a, b = read_log(whole / "model" / "log.csv"), read_log(log)
    assert [r["step"] for r in b] == list(range(1, steps + 1))
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=1e-5)
    va = [r["val_loss"] for r in a if not np.isnan(r["val_loss"])]
    vb = [r["val_loss"] for r in b if not np.isnan(r["val_loss"])]
    np.testing.assert_allclose(vb, va, rtol=1e-5)
    assert load_checkpoint(killed / "model" / "last.safetensors").step == steps


def test_a_killed_vae_stage_continues_the_same_loss_curve(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """The VAE stage killed between checkpoints resumes on the same curve: its batches come
    from (seed, step) alone, out of the panoramas held in memory, so a restart that drew
    other frames, or restored another step's weights, gives other losses."""
    steps = 30
    env = os.environ | {"OMP_NUM_THREADS": "1"}

    def cmd(run: Path) -> list[str]:
        return [
            sys.executable, "-m", "egonav_cli.train", str(split_dataset), "-o", str(run),
            "--config", str(short_toml), "--vae-steps", str(steps), "--max-steps", "1",
            "--device", "cpu", "-q",
        ]  # fmt: skip

    whole = tmp_path / "whole"
    subprocess.run(cmd(whole), check=True, env=env)
    killed = tmp_path / "killed"
    log = killed / "vae" / "log.csv"
    _kill_past_the_second_checkpoint(cmd(killed), log, env, 180)
    assert 12 <= len(read_log(log)) < steps, len(read_log(log))
    subprocess.run(cmd(killed), check=True, env=env)
    a, b = read_log(whole / "vae" / "log.csv"), read_log(log)
    assert [r["step"] for r in b] == list(range(1, steps + 1))
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=1e-5)
    assert load_checkpoint(killed / "vae" / "last.safetensors").step == steps


def test_resume_refuses_another_config_and_force_starts_over(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(short_toml),
                       "--model", "traj_only", "--max-steps", "6")  # fmt: skip
    assert code == 0, out
    ck = load_checkpoint(run / "model" / "last.safetensors")
    assert ck.step == 6 and set(ck.normalizers) == {"state", "future"}
    record = json.loads((run / "run.json").read_text())
    assert [k[1] for k in record["splits"]["val"]] == ["val"]
    assert [k[1] for k in record["splits"]["train"]] == ["train"]
    other = tmp_path / "other.toml"
    other.write_text(SHORT_TOML.replace("batch_size = 8", "batch_size = 4"))
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(other),
                       "--model", "traj_only", "--max-steps", "6")  # fmt: skip
    assert code == 2 and "train.batch_size: 8 != 4" in out and len(out.strip().splitlines()) == 1
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(other),
                       "--model", "traj_only", "--max-steps", "3", "--force")  # fmt: skip
    assert code == 0, out
    assert load_checkpoint(run / "model" / "last.safetensors").config.train.batch_size == 4
    # a longer run resumes at the checkpoint's step
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(other),
                       "--model", "traj_only", "--max-steps", "5")  # fmt: skip
    assert code == 0 and "resumed at 3" in out, out
    # the same run started again finds it finished and says so, with no loss of a step not run
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(other),
                       "--model", "traj_only", "--max-steps", "5")  # fmt: skip
    assert code == 0 and "5 steps, finished before (best val" in out and "nan" not in out, out


def test_the_best_checkpoint_is_the_lowest_validation_loss(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(short_toml),
                       "--model", "traj_only", "--max-steps", "20")  # fmt: skip
    assert code == 0, out
    rows = [r for r in read_log(run / "model" / "log.csv") if not np.isnan(r["val_loss"])]
    assert [r["step"] for r in rows] == [5, 10, 15, 20]
    best = min(rows, key=lambda r: r["val_loss"])
    assert load_checkpoint(run / "model" / "best.safetensors").step == best["step"]
    assert (run / "tb").is_dir() and (run / "summary.json").exists()


def test_vae_then_latents_then_diffusion(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(short_toml),
                       "--vae-steps", "4", "--max-steps", "3")  # fmt: skip
    assert code == 0, out
    vae = load_checkpoint(run / "vae" / "best.safetensors", kind="vae")
    model = load_checkpoint(run / "model" / "best.safetensors", kind="diffusion")
    assert model.extra["vae_sha256"] == vae.weights_sha256
    assert set(model.normalizers) == {"state", "latent", "future"}
    cached = sorted((run / "latents" / vae.weights_sha256[:16]).glob("*.npy"))
    # train and val recordings: posterior means and standard deviations
    assert len(cached) == 4 and sum(p.name.endswith(".std.npy") for p in cached) == 2
    std = np.load(next(p for p in cached if p.name.endswith(".std.npy")))
    assert (std > 0).all() and np.isfinite(std).all()
    # another run may take this VAE; one of another latent size is refused
    code, out = _train(str(split_dataset), "-o", str(tmp_path / "again"), "--config",
                       str(short_toml), "--vae", str(run), "--max-steps", "2")  # fmt: skip
    assert code == 0 and "vae:" not in out, out
    bigger = tmp_path / "bigger.toml"
    bigger.write_text(SHORT_TOML.replace("future_steps = 20", "future_steps = 20\nlatent_dim = 32"))
    code, out = _train(str(split_dataset), "-o", str(tmp_path / "no"), "--config", str(bigger),
                       "--vae", str(run), "--max-steps", "2")  # fmt: skip
    assert code == 2 and "latent has 64 numbers, the config 32" in out
    assert not (tmp_path / "no").exists()


def test_vae_only_stops_after_the_vae_and_the_whole_request_resumes_there(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """The bench's VAE job: `vae_only` trains the VAE and nothing after it (no latents, no
    model); the same request without it finds the VAE finished and trains the model on it. A
    run that trains no VAE refuses `vae_only` and writes nothing."""
    import dataclasses

    from egonav_model.config import load_config
    from egonav_model.errors import ConfigError
    from egonav_model.train import TrainRequest, train

    cfg = load_config(short_toml)
    run = tmp_path / "run"
    req = TrainRequest(
        (str(split_dataset),), str(run), cfg, max_steps=2, vae_steps=3, device="cpu",
        vae_only=True,
    )  # fmt: skip
    first = train(req)
    assert first.vae is not None and first.vae.steps == 3
    assert first.model.steps == 0 and not first.model.checkpoint
    assert "model:" not in first.text() and "vae: 3 steps" in first.text()
    assert (run / "vae" / "best.safetensors").exists()
    assert not (run / "model").exists() and not (run / "latents").exists()
    vae_sha = load_checkpoint(run / "vae" / "best.safetensors", kind="vae").weights_sha256
    whole = train(dataclasses.replace(req, vae_only=False))
    assert whole.vae is not None and whole.vae.finished_before
    assert whole.model is not None and whole.model.steps == 2
    model = load_checkpoint(run / "model" / "best.safetensors", kind="diffusion")
    assert model.extra["vae_sha256"] == vae_sha
    other = tmp_path / "other"
    with pytest.raises(ConfigError, match="trains no VAE, as it is given one"):
        train(dataclasses.replace(req, run_dir=str(other), vae=str(run)))
    assert not other.exists()


def test_a_mirrored_run_sees_the_mirrored_scene_and_fits_both(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """train.mirror_augment on a model that sees the VM: the training recordings' mirrored
    panoramas are encoded into the latent cache beside the others (the validation windows
    are never mirrored), and the normalisers are fitted on the windows and their mirror
    images, so the left-right channels are centred on 0 exactly: a fit on the unmirrored
    windows alone, or a cache that skipped the mirrored latents, fails."""
    mirrored = tmp_path / "mirror.toml"
    mirrored.write_text(short_toml.read_text() + "mirror_augment = true\n")
    run = tmp_path / "run"
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(mirrored),
                       "--vae-steps", "2", "--max-steps", "3")  # fmt: skip
    assert code == 0, out
    model = load_checkpoint(run / "model" / "best.safetensors", kind="diffusion")
    assert model.config.train.mirror_augment
    vae = load_checkpoint(run / "vae" / "best.safetensors", kind="vae")
    names = sorted(p.name for p in (run / "latents" / vae.weights_sha256[:16]).glob("*.npy"))
    train_ids = {k[1] for k in json.loads((run / "run.json").read_text())["splits"]["train"]}
    assert [n for n in names if "-mirror" in n] and all(
        n.split("-")[0] in train_ids for n in names if "-mirror" in n
    ), names
    assert len([n for n in names if "-mirror" not in n]) > len([n for n in names if "-mirror" in n])
    state, future = model.normalizers["state"], model.normalizers["future"]
    for ch in (1, 4, 6, 8):  # y, and the entries a mirror negates
        assert state.offset[ch] == pytest.approx(0.0, abs=1e-9)
    f = np.asarray(future.offset).reshape(-1, 9)
    np.testing.assert_allclose(f[:, 1], 0.0, atol=1e-9)
    plain = tmp_path / "plain"
    code, out = _train(str(split_dataset), "-o", str(plain), "--config", str(short_toml),
                       "--vae", str(run), "--max-steps", "2")  # fmt: skip
    assert code == 0, out
    unmirrored = load_checkpoint(plain / "model" / "best.safetensors", kind="diffusion")
    assert abs(unmirrored.normalizers["state"].offset[1]) > 1e-6  # the walks are not symmetric


@pytest.mark.parametrize("model", ["lstm", "cxa", "rgbd_only", "no_vm_prediction"])
def test_every_model_that_sees_the_vm_trains_on_mirrored_windows(
    model: str, split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """The baselines and ablations take the mirrored scene too (the bench trains them all
    under one config): a model whose batches lacked the mirrored latents would be refused."""
    mirrored = tmp_path / "mirror.toml"
    mirrored.write_text(short_toml.read_text() + "mirror_augment = true\n")
    run = tmp_path / model
    code, out = _train(str(split_dataset), "-o", str(run), "--config", str(mirrored),
                       "--model", model, "--vae-steps", "2", "--max-steps", "2")  # fmt: skip
    assert code == 0, out
    assert list((run / "latents").glob("*/*-mirror.npy")), out


def test_runs_of_one_vae_share_a_latent_cache(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """--latent-cache: a second run of the same VAE reads the latents the first encoded
    (nothing is written again, nothing lands in its own folder); a cache that ignored the
    option, or re-encoded, fails."""
    shared = tmp_path / "latents"
    first = tmp_path / "first"
    code, out = _train(str(split_dataset), "-o", str(first), "--config", str(short_toml),
                       "--vae-steps", "2", "--max-steps", "2",
                       "--latent-cache", str(shared))  # fmt: skip
    assert code == 0, out
    files = sorted(shared.glob("*/*"))
    assert files and not (first / "latents").exists()
    stamps = {f: f.stat().st_mtime_ns for f in files}
    second = tmp_path / "second"
    code, out = _train(str(split_dataset), "-o", str(second), "--config", str(short_toml),
                       "--vae", str(first), "--max-steps", "2",
                       "--latent-cache", str(shared))  # fmt: skip
    assert code == 0, out
    assert {f: f.stat().st_mtime_ns for f in sorted(shared.glob("*/*"))} == stamps
    assert not (second / "latents").exists()


def _refused(args: list[str], run: Path, needle: str) -> None:
    code, out = _train(*args, "-o", str(run))
    assert code == 2, out
    lines = out.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out
    assert not run.exists()


def test_bad_input_is_one_line_and_writes_nothing(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    cfg = ["--config", str(short_toml)]
    # a dataset without vm/
    bare = copy_dataset(split_dataset, tmp_path / "bare")
    shutil.rmtree(bare / "vm")
    _refused([str(bare), *cfg], run, "run egonav-build-vm")
    # recordings too short for one window
    _refused([str(split_dataset), "--config", "tiny"], run, "one needs 10 s of continuous")
    # an unknown config name or field
    _refused([str(split_dataset), "--config", "huge"], run, "unknown config 'huge'")
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "tiny"\n[train]\nlearning_rate = 1\n')
    _refused([str(split_dataset), "--config", str(bad)], run, "train.learning_rate")
    _refused([str(split_dataset), *cfg, "--model", "lstmx"], run, "unknown model variant")
    # NaN in the data names the recording and the frame
    nan = copy_dataset(split_dataset, tmp_path / "nan")
    part = nan / "frames/recording_id=train/part-0.parquet"
    t = pq.read_table(part)
    pos = t.column("position_m").combine_chunks().flatten().to_numpy().copy()
    pos[3 * 42 + 1] = np.nan
    i = t.schema.get_field_index("position_m")
    t = t.set_column(i, "position_m", pa.FixedSizeListArray.from_arrays(pa.array(pos), 3))
    pq.write_table(t, part)
    _refused([str(nan), *cfg, "--model", "traj_only"], run, "frame 42 has a non-finite pose")
    _refused([str(tmp_path / "nowhere"), *cfg], run, "is not an EgoNav dataset")


@pytest.mark.slow
@pytest.mark.parametrize(("model", "port"), [("traj_only", 29533), ("diffusion", 29534)])
def test_ddp_on_two_cpu_processes_matches_one(
    split_dataset: Path, short_toml: Path, tmp_path: Path, model: str, port: int
) -> None:
    """torchrun with 2 gloo ranks, each half of every batch: the averaged gradient is the
    whole batch's, so the loss curve matches the one-process run's. The full model trains
    its VAE first: its MMD is taken over both ranks' latents (gathered) and its draws are
    the whole batch's, sliced, so that stage matches too (per-rank MMDs of half batches and
    each rank's own draws would give another curve), and with it the latents the diffusion
    model learns from."""
    steps = 6
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    one, two = tmp_path / "one", tmp_path / "two"
    cmd = [*_cmd(split_dataset, one, short_toml, steps), "--vae-steps", str(steps)]
    cmd[cmd.index("traj_only")] = model
    subprocess.run(cmd, check=True, env=env)
    torchrun = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                "--master_port", str(port), "-m", "egonav_cli.train"]  # fmt: skip
    cmd2 = [*cmd[3:]]
    cmd2[cmd2.index("-o") + 1] = str(two)
    subprocess.run(torchrun + cmd2, check=True, env=env)
    stages = ("vae", "model") if model == "diffusion" else ("model",)
    for stage in stages:
        a, b = read_log(one / stage / "log.csv"), read_log(two / stage / "log.csv")
        assert [r["step"] for r in b] == list(range(1, steps + 1))
        np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=1e-4)
    ck1 = load_checkpoint(one / "model" / "last.safetensors")
    ck2 = load_checkpoint(two / "model" / "last.safetensors")
    # the full model learns from the VAE's latents, which carry the VAE's rounding (below)
    tol = 1e-3 if model == "diffusion" else 1e-4
    for k in ck1.model:
        np.testing.assert_allclose(ck2.model[k].numpy(), ck1.model[k].numpy(), atol=tol)
    if model == "diffusion":  # the two VAEs as functions: the same latents
        # (not weight by weight: a conv bias just before a GroupNorm has a gradient of
        # rounding noise, which Adam turns into full steps, differently in each run)
        panos = torch.from_numpy(DatasetReader(split_dataset).panoramas("train", [0, 40, 80]))
        encoded = []
        for run in (one, two):
            vae = PanoramaVAE(load_checkpoint(run / "vae" / "last.safetensors").config)
            load_into(vae, load_checkpoint(run / "vae" / "last.safetensors").model, "vae")
            with torch.no_grad():
                encoded.append(vae.eval().encode(panos).numpy())
        np.testing.assert_allclose(encoded[1], encoded[0], atol=1e-3)


def test_vae_batches_from_memory_are_those_decoded_from_the_dataset(built_dataset: Path) -> None:
    """The in-memory panorama cache numbers frames as the per-batch decoder does, across
    recordings: a wrong offset for the second recording, or a batch drawn from another step's
    seed, gives other panoramas."""
    from egonav_data import DatasetReader
    from egonav_model.train import _PanoramaBatches, _Ranks
    from egonav_model.windows import Windows, WindowSpec

    w = Windows([DatasetReader(built_dataset)], WindowSpec(20, 20, 20.0, 5), split=None)
    assert len(w.recordings) == 2
    first = len(w.recordings[0].position_m)
    cached = _PanoramaBatches(w, 12, 3, _Ranks(), cache_mb=4096, ahead=0)
    plain = _PanoramaBatches(w, 12, 3, _Ranks(), cache_mb=0, ahead=2)
    assert cached.cache is not None and plain.cache is None
    picked_second = False
    try:
        for step in (0, 1, 2, 5, 3):
            a, b = cached.get(step), plain.get(step)
            np.testing.assert_array_equal(a, b)
            picks = cached._pick(step)
            picked_second |= bool((picks >= first).any())
            r1 = w.recordings[1]
            for k in np.flatnonzero(picks >= first)[:2]:
                direct = r1.reader.panorama(r1.key.recording_id, int(picks[k] - first))
                np.testing.assert_array_equal(a[k], direct)
        assert picked_second
        assert not np.array_equal(cached.get(0), cached.get(1))
    finally:
        cached.close()
        plain.close()


def test_pose_only_recordings_are_left_out_of_a_model_that_sees_the_vm(
    split_dataset: Path, short_toml: Path, tmp_path: Path
) -> None:
    """A pose-only recording (no keyframes, so no visual memory can ever be made) in a
    dataset is left out of a run whose model sees the VM, and of its evaluation, and both
    say so; one with keyframes but no vm/ is still refused (build-vm has not run). Where
    every training (or test) recording is pose only, the refusal names the way out, not
    egonav-build-vm, which has nothing to build there."""
    import dataclasses

    from egonav_data import IngestConfig, ingest
    from egonav_data.synth import SynthConfig, write_synthetic_recording
    from egonav_model.config import load_config
    from egonav_model.errors import ConfigError
    from egonav_model.evaluate import EvalRequest, evaluate
    from egonav_model.train import TrainRequest, train

    ds = copy_dataset(split_dataset, tmp_path / "ds")
    recs = []
    for name, split, seed in (("poses_train", "train", 11), ("poses_test", "test", 12)):
        cfg = SynthConfig(duration_s=8.0, width=64, height=48, seed=seed, split=split)
        write_synthetic_recording(tmp_path / f"{name}.mcap", cfg)
        recs.append(tmp_path / f"{name}.mcap")
    assert ingest(recs, ds, IngestConfig(pose_only=True)).ok
    reader = DatasetReader(ds)
    assert len(reader.keyframes("poses_train")["keyframe_index"]) == 0
    # the reader: a pass over every panorama leaves them out; by name, it says why
    assert {rid for rid, _, _ in reader.iter_panoramas()} == {"train", "val", "test"}
    from egonav_data import DatasetError

    with pytest.raises(DatasetError, match="'poses_test' is pose only .* none can be built"):
        reader.panorama("poses_test", 0)
    cfg = load_config(short_toml)
    req = TrainRequest((str(ds),), str(tmp_path / "run"), cfg, max_steps=1, vae_steps=1)
    summary = train(req)
    assert summary.left_out == [f"poses_train ({ds.resolve()})"]
    assert "left out, pose only (no keyframes, so no visual memory): poses_train" in summary.text()
    record = json.loads((tmp_path / "run" / "run.json").read_text())
    assert [k[1] for k in record["splits"]["train"]] == ["train"]
    # a trajectory-only model trains on it
    traj_cfg = load_config(short_toml, variant="traj_only")
    # (one dataset given as a string is that folder, not its letters)
    traj = train(
        dataclasses.replace(req, datasets=str(ds), run_dir=str(tmp_path / "traj"), config=traj_cfg)  # type: ignore[arg-type]
    )
    assert traj.left_out == []
    record = json.loads((tmp_path / "traj" / "run.json").read_text())
    assert [k[1] for k in record["splits"]["train"]] == ["poses_train", "train"]
    result = evaluate(EvalRequest((str(tmp_path / "run"),), (str(ds),), str(tmp_path / "ev"),
                                  plots=False, forks=False))  # fmt: skip
    assert result.summary["left_out"] == [f"poses_test ({ds.resolve()})"]
    assert "left out, pose only" in result.text()
    # every training recording pose only: refused, naming the way out
    only = tmp_path / "only"
    assert ingest([recs[0]], only, IngestConfig(pose_only=True)).ok
    with pytest.raises(ConfigError, match="every training recording .* is pose only"):
        train(dataclasses.replace(req, datasets=(str(only),), run_dir=str(tmp_path / "r2")))
    assert not (tmp_path / "r2").exists()
    assert ingest([recs[1]], only, IngestConfig(pose_only=True)).ok
    with pytest.raises(ConfigError, match="test recordings of .* are pose only"):
        evaluate(EvalRequest((str(tmp_path / "traj"),), (str(only),), str(tmp_path / "ev2")))
    assert not (tmp_path / "ev2").exists()
