"""Model config: named sizes, variants, validation that names the field, TOML overrides."""

from __future__ import annotations

from pathlib import Path

import pytest

from egonav_model.config import (
    CONFIG_NAMES,
    VARIANTS,
    ModelConfig,
    load_config,
    model_config,
    named_config,
)
from egonav_model.errors import ConfigError


def test_defaults_follow_the_paper() -> None:
    c = named_config("paper")
    assert (c.past_steps, c.future_steps, c.rate_hz, c.state_dim, c.latent_dim) == (
        100,
        100,
        20.0,
        9,
        64,
    )
    assert c.diffusion.num_train_timesteps == 1000
    assert c.diffusion.prediction_type == "epsilon" and c.diffusion.cfg_drop_prob == 0.1
    # the CPU sizes predict x0, which learns in the steps a CPU affords
    assert {named_config(n).diffusion.prediction_type for n in ("tiny", "cpu")} == {"sample"}
    assert (c.diffusion.hybrid_ddim_steps, c.diffusion.hybrid_ddpm_steps) == (20, 5)
    assert c.target_channels == 73 and c.panorama_channels == 12
    assert CONFIG_NAMES == ("tiny", "cpu", "paper", "ethucy")


@pytest.mark.parametrize(
    ("variant", "field", "value", "channels"),
    [
        ("diffusion", "use_attention", True, 73),
        ("no_attention", "use_attention", False, 73),
        ("rgbd_only", "use_semantics", False, 73),
        ("no_vm_prediction", "predict_latents", False, 9),
        ("markov_past", "past_steps", 3, 73),
        ("traj_only", "use_panorama", False, 9),
    ],
)
def test_variants_fix_their_field(variant: str, field: str, value: object, channels: int) -> None:
    c = model_config(variant, "tiny")
    assert c.variant == variant and getattr(c, field) == value
    assert c.target_channels == channels
    # only the variant's own fields differ from the base
    changed = {d.split(":")[0] for d in named_config("tiny").diff(c)}
    assert changed <= {"variant", *VARIANTS[variant]}
    # switching variants undoes the previous one
    back = model_config("diffusion", c)
    assert back.diff(named_config("tiny")) == []


def test_rgbd_only_drops_the_class_channels() -> None:
    assert model_config("rgbd_only", "cpu").panorama_channels == 4


def test_baselines_are_variants_of_their_own_family() -> None:
    assert model_config("lstm", "tiny").family == "lstm"
    assert model_config("no_attention", "tiny").family == "diffusion"
    cv = model_config("cv", "tiny")
    assert not cv.use_panorama and cv.target_channels == 9
    # the baselines never hit the UNet's horizon rule; the CXA's token stride has its own
    assert model_config("lstm", "tiny").replace(future_steps=30).future_steps == 30
    with pytest.raises(ConfigError, match=r"future_steps=25 is not a multiple of cxa.token_str"):
        model_config("cxa", "tiny").replace(future_steps=25)


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ConfigError, match=r"unknown model variant 'gru'.*no_attention.*cxa"):
        model_config("gru")
    with pytest.raises(ConfigError, match=r"unknown config 'huge'.*tiny, cpu, paper"):
        named_config("huge")


def test_a_horizon_the_unet_cannot_halve_is_refused_with_the_fix() -> None:
    base = named_config("cpu")
    with pytest.raises(ConfigError) as err:
        base.override({"unet": {"widths": [64, 128, 256, 256]}})
    msg = str(err.value)
    assert "future_steps=100" in msg and "multiple of 8" in msg
    assert "at most 3 entries" in msg and "future_steps = 104" in msg
    # the ETH/UCY horizon (12 steps) goes through 3 levels
    assert base.override({"future_steps": 12, "past_steps": 8}).future_steps == 12


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"unet": {"widths": [60, 128]}}, r"unet.widths\[0\] must be a positive multiple of"),
        ({"unet": {"widths": "wide"}}, "unet.widths must be a list of integers, got 'wide'"),
        ({"unet": {"attention_heads": 5}}, "unet.attention_heads must be a divisor"),
        ({"unet": {"attention_layers": 0}}, "use_attention = false"),
        ({"unet": {"kernel_size": 4}}, "unet.kernel_size must be an odd"),
        ({"diffusion": {"cfg_drop_prob": 1.5}}, r"diffusion.cfg_drop_prob must be in \[0, 1\)"),
        ({"diffusion": {"beta_schedule": "cubic"}}, "diffusion.beta_schedule must be one of"),
        ({"diffusion": {"prediction_type": "v"}}, "diffusion.prediction_type must be one of"),
        ({"diffusion": {"cfg_drop_prob": 0.0, "guidance_scale": 2.0}}, "no unconditional"),
        ({"diffusion": {"guidance_from_t": 1000}}, "guidance_from_t must be a timestep from 0"),
        ({"diffusion": {"state_weight": 1.0}}, "state_weight must be between 0 and 1"),
        (
            {"vae": {"widths": [16, 16, 16, 16], "strides": [2, 2, 7, 3]}},
            "vae.strides must be positive with a product",
        ),
        ({"vae": {"strides": [2, 2]}}, r"vae.strides must be as long as vae.widths"),
        ({"vae": {"mmd_kernel": "linear"}}, "vae.mmd_kernel must be one of imq, rbf"),
        ({"vae": {"activation": "relu"}}, "vae.activation must be one of mish, silu"),
        ({"unet": {"activation": "gelu"}}, "unet.activation must be one of mish, silu"),
        (
            {"vae": {"widths": [16, 32, 64], "strides": [1, 6, 6], "patchify": True}},
            r"vae.strides\[0\] must be at least 2 with vae.patchify",
        ),
        ({"train": {"lr": -1.0}}, "train.lr must be positive, got -1.0"),
        ({"train": {"ema_decay": 1.0}}, "train.ema_decay must be in"),
        ({"past_steps": 0}, "past_steps must be positive, got 0"),
        ({"use_attention": 1}, "use_attention must be true or false, got 1"),
        ({"future_steps": 10.5}, "future_steps must be an integer"),
        ({"use_panorama": False}, "predict_latents = true needs use_panorama = true"),
        ({"variant": "no_attention"}, r"variant 'no_attention' means use_attention = false"),
        ({"train": {"scale_augment": [1.5, 0.7]}}, r"train.scale_augment must be \[low, high\]"),
        ({"train": {"scale_augment": [0.8, 1.0]}}, "needs a trajectory-only model"),
    ],
)
def test_bad_values_name_the_field(changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        named_config("cpu").override(changes)


def test_unknown_fields_are_refused_by_name() -> None:
    with pytest.raises(ConfigError, match=r"unknown config field\(s\) unet.widht in \[unet\]"):
        named_config("cpu").override({"unet": {"widht": [64]}})
    with pytest.raises(ConfigError, match=r"unknown config field\(s\) horizon;"):
        named_config("cpu").override({"horizon": 5})


def test_dict_round_trip_hash_and_diff() -> None:
    c = model_config("markov_past", "cpu")
    again = ModelConfig.from_dict(c.to_dict())
    assert again == c and again.hash() == c.hash()
    other = c.override({"unet": {"kernel_size": 7}})
    assert other.hash() != c.hash()
    assert c.diff(other) == ["unet.kernel_size: 3 != 7"]


def test_toml_overrides_a_named_base(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(
        'base = "tiny"\nvariant = "no_attention"\nfuture_steps = 40\n'
        "[unet]\nwidths = [16, 32]\nkernel_size = 3\n[train]\nlr = 3e-4\n"
    )
    c = load_config(path)
    assert c.name == "tiny" and c.variant == "no_attention" and not c.use_attention
    assert c.future_steps == 40 and c.unet.widths == (16, 32) and c.unet.kernel_size == 3
    assert c.train.lr == 3e-4
    # everything else stays the base's
    assert c.vae == named_config("tiny").vae and c.diffusion == named_config("tiny").diffusion
    # the variant argument wins over the file's
    assert load_config(path, variant="diffusion").use_attention
    assert load_config("paper") == named_config("paper")
    assert load_config("tiny", variant="traj_only").variant == "traj_only"


def test_bad_toml_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("unet = [\n")
    with pytest.raises(ConfigError, match="is not valid TOML"):
        load_config(bad)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[vae]\nlatent = 32\n")
    with pytest.raises(ConfigError, match=r"vae.latent in \[vae\]"):
        load_config(unknown)
    clash = tmp_path / "clash.toml"
    clash.write_text('variant = "markov_past"\npast_steps = 50\n')
    with pytest.raises(ConfigError, match="variant 'markov_past' means past_steps = 3"):
        load_config(clash)
    with pytest.raises(ConfigError, match="give one of tiny, cpu, paper, ethucy or a .toml file"):
        load_config("small")


def test_a_saved_config_without_the_later_fields_keeps_its_old_meaning() -> None:
    """A checkpoint saved before loss_balance, scaled_skip, smooth_hz and state_target existed
    must load as the model it was (plain mean loss, constant skip, no smoothing, the states
    denoised as they are), not with today's
    defaults; a saved config that has them keeps them."""
    data = named_config("cpu").to_dict()
    for name in ("loss_balance", "scaled_skip", "smooth_hz", "state_target", "offset_norm"):
        del data["diffusion"][name]
    del data["train"]["scale_augment"], data["train"]["mirror_augment"]
    old = ModelConfig.from_dict(data)
    assert old.train.scale_augment == (1.0, 1.0) and not old.train.mirror_augment
    assert old.diffusion.loss_balance == "channels" and not old.diffusion.scaled_skip
    assert old.diffusion.smooth_hz == 0.0 and old.temporal_basis == 0
    assert old.diffusion.state_target == "states"  # the states, not offsets: no normaliser
    new = ModelConfig.from_dict(named_config("cpu").to_dict())
    assert new == named_config("cpu") and new.temporal_basis == 13


def test_scale_augment_beyond_the_clipped_box_is_refused() -> None:
    traj = model_config("traj_only", "tiny")
    assert traj.diffusion.clip_sample
    with pytest.raises(ConfigError, match="clip_sample = true clips"):
        traj.override({"train": {"scale_augment": [0.8, 1.2]}})
    ok = named_config("ethucy").override({"train": {"scale_augment": [0.67, 1.5]}})
    assert ok.train.scale_augment == (0.67, 1.5)
