"""EgoNav model: the ego frame and states, the panorama VAE, the trajectory diffusion model.

What reads data (the ego frame, windows, training, the predictor) leans on `egonav_data` and is
imported on first use, so that the model core (config, VAE, UNet, samplers, checkpoints)
imports without it.
"""

from __future__ import annotations

from typing import Any

from .checkpoint import (
    Checkpoint,
    load_checkpoint,
    load_into,
    load_optimizer_state,
    optimizer_path,
    save_checkpoint,
)
from .config import (
    CONFIG_NAMES,
    NUM_CLASSES,
    PANORAMA_SHAPE,
    VARIANTS,
    DiffusionConfig,
    ModelConfig,
    TrainConfig,
    UNetConfig,
    VAEConfig,
    load_config,
    model_config,
    named_config,
)
from .diffusion import EMA, TrajectoryDiffusion
from .errors import CheckpointError, ConfigError, EgonavModelError, ShapeError
from .normalize import Normalizer
from .schedulers import SAMPLERS, DDIMSampler, DDPMSampler, HybridSampler, Sampler, make_sampler
from .unet1d import ConditionalUnet1D
from .vae import PanoramaVAE, VAELoss, panorama_to_input

__all__ = [
    "CONFIG_NAMES",
    "EMA",
    "NUM_CLASSES",
    "PANORAMA_SHAPE",
    "SAMPLERS",
    "VARIANTS",
    "Checkpoint",
    "CheckpointError",
    "ConditionalUnet1D",
    "ConfigError",
    "DDIMSampler",
    "DDPMSampler",
    "DiffusionConfig",
    "EgonavModelError",
    "HybridSampler",
    "ModelConfig",
    "Normalizer",
    "PanoramaVAE",
    "Prediction",
    "Predictor",
    "Sampler",
    "ShapeError",
    "StreamingPredictor",
    "TrainConfig",
    "TrainRequest",
    "TrainSummary",
    "TrajectoryDiffusion",
    "UNetConfig",
    "VAEConfig",
    "VAELoss",
    "WindowSpec",
    "Windows",
    "ego_frame",
    "load_checkpoint",
    "load_config",
    "load_into",
    "load_optimizer_state",
    "make_sampler",
    "model_config",
    "named_config",
    "optimizer_path",
    "ortho6d_to_rotation",
    "panorama_to_input",
    "save_checkpoint",
    "to_ego_states",
]

_LAZY = {
    "ego_frame": "ego",
    "ortho6d_to_rotation": "ego",
    "to_ego_states": "ego",
    "Prediction": "predictor",
    "Predictor": "predictor",
    "StreamingPredictor": "predictor",
    "TrainRequest": "train",
    "TrainSummary": "train",
    "WindowSpec": "windows",
    "Windows": "windows",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        module = importlib.import_module(f".{_LAZY[name]}", __name__)
        return getattr(module, name)
    raise AttributeError(f"module 'egonav_model' has no attribute {name!r}")
