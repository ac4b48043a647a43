"""Checkpoints and normalisers: round trips, and one clear error line for a missing,
truncated, corrupt or mismatched checkpoint."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from egonav_model.checkpoint import (
    load_checkpoint,
    load_into,
    load_optimizer_state,
    optimizer_path,
    save_checkpoint,
)
from egonav_model.config import model_config, named_config
from egonav_model.diffusion import EMA, TrajectoryDiffusion
from egonav_model.errors import CheckpointError, ShapeError
from egonav_model.normalize import Normalizer

ROOT = Path(__file__).resolve().parents[1]


def trained(tmp_path: Path) -> tuple[TrajectoryDiffusion, EMA, torch.optim.Optimizer, Path]:
    torch.manual_seed(0)
    cfg = named_config("tiny")
    model = TrajectoryDiffusion(cfg)
    ema = EMA(model, 0.9)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = torch.randn(2, 100, 73)
    loss = model.loss(x, torch.randn(2, 100, 9), torch.randn(2, 64))
    loss.backward()
    opt.step()
    ema.update(model)
    norm = {"states": Normalizer.fit(np.random.default_rng(0).normal(size=(50, 9)))}
    path = save_checkpoint(
        tmp_path / "step_1",
        kind="diffusion",
        config=cfg,
        model=model.state_dict(),
        ema=ema.state_dict(),
        ema_updates=ema.updates,
        normalizers=norm,
        step=1,
        optimizer=opt.state_dict(),
        extra={"vae_sha256": "abc"},
    )
    return model, ema, opt, path


def one_line(exc: pytest.ExceptionInfo[CheckpointError]) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and exc.value.__cause__ is None
    assert exc.value.__context__ is None or exc.value.__suppress_context__  # no chained trace
    return msg


def test_round_trip_restores_everything(tmp_path: Path) -> None:
    model, ema, opt, path = trained(tmp_path)
    assert path.name == "step_1.safetensors" and optimizer_path(path).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        optimizer_path(path).name,
        "step_1.safetensors",
    ]  # no temporary files left behind
    assert optimizer_path(path).name.startswith("step_1.optim-")
    ck = load_checkpoint(path, expected_config=named_config("tiny"), kind="diffusion")
    assert ck.config == named_config("tiny") and ck.step == 1 and ck.ema_updates == 1
    assert ck.extra == {"vae_sha256": "abc"} and len(ck.weights_sha256) == 64
    assert ck.normalizers["states"] == Normalizer.fit(np.random.default_rng(0).normal(size=(50, 9)))
    fresh = TrajectoryDiffusion(ck.config)
    load_into(fresh, ck.model)
    assert ck.ema is not None
    for k, v in model.state_dict().items():
        torch.testing.assert_close(fresh.state_dict()[k], v, rtol=0, atol=0)
        torch.testing.assert_close(ck.ema[k], ema.state_dict()[k], rtol=0, atol=0)
    state = load_optimizer_state(ck)
    opt2 = torch.optim.AdamW(fresh.parameters(), lr=1e-3)
    opt2.load_state_dict(state)
    a, b = opt.state_dict()["state"][0], opt2.state_dict()["state"][0]
    torch.testing.assert_close(a["exp_avg"], b["exp_avg"])
    # saving again replaces the file atomically
    save_checkpoint(path, kind="diffusion", config=ck.config, model=ck.model, step=2)
    assert load_checkpoint(path).step == 2 and load_checkpoint(path).ema is None


@pytest.mark.parametrize("keep", [4, 20, 2000, -100])
def test_a_truncated_checkpoint_is_one_line(tmp_path: Path, keep: int) -> None:
    _, _, _, path = trained(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[:keep])
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    msg = one_line(exc)
    assert str(path) in msg and ("truncated" in msg or "corrupt" in msg)
    assert "earlier checkpoint" in msg


def test_corrupt_weights_and_headers_are_refused(tmp_path: Path) -> None:
    _, _, _, path = trained(tmp_path)
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF  # one flipped bit pattern inside the last tensor
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "do not match their SHA-256" in one_line(exc)
    data = bytearray(path.read_bytes())
    data[12:20] = b"\x00garbage"
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert "corrupt" in one_line(exc)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.safetensors")
    with pytest.raises(CheckpointError, match="is a folder"):
        load_checkpoint(tmp_path)


def test_mismatches_name_the_difference(tmp_path: Path) -> None:
    _, _, _, path = trained(tmp_path)
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path, expected_config=named_config("tiny").override({"latent_dim": 32}))
    assert "latent_dim: 32 != 64" in one_line(exc)
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path, kind="vae")
    assert "holds a 'diffusion' model, not a 'vae'" in one_line(exc)
    ck = load_checkpoint(path)
    other = TrajectoryDiffusion(named_config("tiny").override({"unet": {"cond_dim": 32}}))
    with pytest.raises(CheckpointError) as exc:
        load_into(other, ck.model)
    assert re.search(r"unet\.\S+ has shape \(64,?.*\), the model \(32,?", one_line(exc))
    traj = TrajectoryDiffusion(model_config("traj_only", "tiny"))
    with pytest.raises(CheckpointError, match="unexpected, e.g. unet.latent_embed"):
        load_into(traj, ck.model)


def test_an_optimiser_file_of_another_save_is_refused(tmp_path: Path) -> None:
    _, _, _, path = trained(tmp_path)
    ck = load_checkpoint(path)
    opt_file = optimizer_path(path)
    torch.save({"state": {}, "param_groups": []}, opt_file)
    with pytest.raises(CheckpointError) as exc:
        load_optimizer_state(ck)
    assert "does not belong to checkpoint" in one_line(exc)
    opt_file.unlink()
    with pytest.raises(CheckpointError, match="is missing"):
        load_optimizer_state(ck)


def test_a_safetensors_file_of_someone_else_is_not_a_checkpoint(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    path = tmp_path / "other.safetensors"
    save_file({"w": torch.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="not an EgoNav checkpoint"):
        load_checkpoint(path)


def test_no_pickle_is_ever_loaded_without_weights_only() -> None:
    for src in (ROOT / "egonav_model").rglob("*.py"):
        text = src.read_text()
        for m in re.finditer(r"torch\.load\(", text):
            call = text[m.start() : text.index("\n", text.index(")", m.end()))]
            assert "weights_only=True" in call, f"{src.name}: {call}"


def test_normalizers_fit_round_trip_and_refuse_bad_data() -> None:
    data = np.array([[0.0, 5.0, 1.0], [2.0, 5.0, 3.0], [4.0, 5.0, 5.0]])
    std = Normalizer.fit(data)
    assert std.offset == (2.0, 5.0, 3.0) and std.scale[1] == 1.0  # constant: shift only
    np.testing.assert_allclose(std.scale[0], np.std([0, 2, 4]))
    mm = Normalizer.fit(data, "minmax")
    np.testing.assert_allclose(mm.normalize(data)[:, 0], [-1, 0, 1])
    np.testing.assert_allclose(mm.denormalize(mm.normalize(data)), data)
    t = torch.tensor(data, dtype=torch.float32)
    torch.testing.assert_close(mm.denormalize_tensor(mm.normalize_tensor(t)), t)
    torch.testing.assert_close(
        mm.normalize_tensor(t), torch.tensor(mm.normalize(data), dtype=torch.float32)
    )
    again = Normalizer.from_dict(json.loads(json.dumps(mm.to_dict())))
    assert again == mm
    assert std.concat(Normalizer.identity(2)).channels == 5
    with pytest.raises(ShapeError, match="row 1 holds NaN"):
        Normalizer.fit(np.array([[0.0], [np.nan]]))
    with pytest.raises(ShapeError, match="3 channels, the data's last axis 2"):
        std.normalize(np.zeros((4, 2)))
    with pytest.raises(CheckpointError, match="bad normaliser record"):
        Normalizer.from_dict({"mode": "standard", "offset": [0.0]})


def test_a_save_killed_between_its_two_files_still_resumes(tmp_path: Path) -> None:
    """The optimiser file of a new save lands first; the old weights must still find theirs."""
    import egonav_model.checkpoint as cp

    model, _, opt, path = trained(tmp_path)
    old = load_optimizer_state(load_checkpoint(path))
    real = cp._atomic_write
    calls: list[Path] = []

    def dies_on_the_weights(target: Path, blob: bytes) -> None:
        calls.append(target)
        if target.suffix == ".safetensors":
            raise KeyboardInterrupt  # killed after the optimiser file, before the weights
        real(target, blob)

    cp._atomic_write = dies_on_the_weights  # type: ignore[assignment]
    try:
        opt.param_groups[0]["lr"] = 0.123  # another optimiser state
        with pytest.raises(KeyboardInterrupt):
            save_checkpoint(
                path, kind="diffusion", config=named_config("tiny"), model=model.state_dict(),
                optimizer=opt.state_dict(),
            )  # fmt: skip
    finally:
        cp._atomic_write = real  # type: ignore[assignment]
    assert len(calls) == 2
    again = load_optimizer_state(load_checkpoint(path))
    assert again["param_groups"][0]["lr"] == old["param_groups"][0]["lr"] != 0.123
