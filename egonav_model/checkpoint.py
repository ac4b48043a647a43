"""Checkpoints: one safetensors file a save, written atomically, loaded without pickles.

`NAME.safetensors` holds the weights (`model/...`) and the EMA weights (`ema/...`) as tensors,
and in its metadata the config (JSON), the normalisers, the step, a SHA-256 of every tensor's
bytes (safetensors checks the layout, not the values) and, when an optimiser was saved, the
SHA-256 of `NAME.optim-<sha>.pt` beside it (the optimiser's state dict, `torch.save`, read back with
`weights_only=True`). A predictor needs only the safetensors file.

Every file is written to a temporary name in the same folder, flushed to disk and renamed over
the target (`os.replace`), so a reader never sees half a checkpoint. The optimiser file goes
first, under a name of its own hash, then the weights file that names that hash, then the
earlier saves' optimiser files are removed: a crash anywhere leaves weights whose own
optimiser file is there, so a killed run resumes exactly.

Loading refuses a missing, truncated, corrupt or mismatched checkpoint with one
`CheckpointError` line that names the file, what is wrong and what to do.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save
from torch import Tensor, nn

from .config import ModelConfig
from .errors import CheckpointError, ConfigError
from .normalize import Normalizer

__all__ = [
    "CHECKPOINT_FORMAT",
    "Checkpoint",
    "load_checkpoint",
    "load_into",
    "load_optimizer_state",
    "optimizer_path",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "egonav-checkpoint"
FORMAT_VERSION = 1
_MAX_HEADER = 100_000_000


@dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint holds. `weights_sha256` identifies the weights (e.g. a VAE's latent
    cache is keyed by it)."""

    path: Path
    kind: str
    config: ModelConfig
    model: dict[str, Tensor]
    ema: dict[str, Tensor] | None
    normalizers: dict[str, Normalizer]
    step: int
    ema_updates: int
    weights_sha256: str
    has_optimizer: bool
    extra: dict[str, Any] = field(default_factory=dict)


def optimizer_path(path: str | Path, sha256: str | None = None) -> Path:
    """The optimiser state's file beside a checkpoint: NAME.optim-<its SHA-256, 12 digits>.pt
    (the checkpoint's own, read from its record, when `sha256` is not given). Named by its
    hash, a new save's optimiser file never replaces the one the current weights name: a save
    killed between the two files leaves a checkpoint that still resumes exactly."""
    p = Path(path)
    stem = p.name.removesuffix(".safetensors")
    if sha256 is None:
        sha256 = _read_header(p, p.read_bytes()).get("optimizer_sha256", "") if p.exists() else ""
    return p.with_name(f"{stem}.optim-{sha256[:12]}.pt" if sha256 else f"{stem}.optim.pt")


def _tensor_digest(tensors: Mapping[str, Tensor]) -> str:
    h = hashlib.sha256()
    for key in sorted(tensors):
        t = tensors[key].contiguous()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _atomic_write(path: Path, blob: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(blob)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_checkpoint(
    path: str | Path,
    *,
    kind: str,
    config: ModelConfig,
    model: Mapping[str, Tensor],
    ema: Mapping[str, Tensor] | None = None,
    ema_updates: int = 0,
    normalizers: Mapping[str, Normalizer] | None = None,
    step: int = 0,
    optimizer: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write a checkpoint atomically; returns its path (`.safetensors` appended if missing).

    kind: what the weights are (`vae`, `diffusion`, a baseline's name); model / ema: state
    dicts; optimizer: the optimiser's state dict (saved beside, for resuming); extra: any
    JSON-serialisable record (e.g. the VAE checkpoint's weights hash a diffusion model used).
    """
    p = Path(path)
    if p.suffix != ".safetensors":
        p = p.with_name(p.name + ".safetensors")
    tensors = {f"model/{k}": v.detach().cpu().contiguous().clone() for k, v in model.items()}
    if ema is not None:
        tensors |= {f"ema/{k}": v.detach().cpu().contiguous().clone() for k, v in ema.items()}
    opt_sha = ""
    if optimizer is not None:
        buf = _torch_save_bytes(dict(optimizer))
        opt_sha = hashlib.sha256(buf).hexdigest()
        _atomic_write(optimizer_path(p, opt_sha), buf)
    metadata = {
        "format": CHECKPOINT_FORMAT,
        "format_version": str(FORMAT_VERSION),
        "kind": kind,
        "config": config.to_json(),
        "normalizers": json.dumps({k: v.to_dict() for k, v in (normalizers or {}).items()}),
        "step": str(int(step)),
        "ema_updates": str(int(ema_updates)),
        "has_ema": str(ema is not None),
        "tensor_sha256": _tensor_digest(tensors),
        "optimizer_sha256": opt_sha,
        "extra": json.dumps(dict(extra or {})),
    }
    _atomic_write(p, st_save(tensors, metadata=metadata))
    keep = optimizer_path(p, opt_sha).name if opt_sha else None
    stem = p.name.removesuffix(".safetensors")
    for old in p.parent.glob(f"{stem}.optim*.pt"):  # those of earlier saves of this name
        if old.name != keep:
            old.unlink(missing_ok=True)
    return p


def _torch_save_bytes(obj: dict[str, Any]) -> bytes:
    import io

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _read_header(path: Path, data: bytes) -> dict[str, str]:
    size = len(data)
    if size < 8:
        raise CheckpointError(
            f"checkpoint {path} is truncated ({size} bytes): it was not written to the end; "
            "delete it and use an earlier checkpoint"
        )
    n = int.from_bytes(data[:8], "little")
    if n > _MAX_HEADER:
        kind = "not a checkpoint (a .safetensors file egonav-train wrote), or a corrupt one"
        if path.suffix == ".pt":
            kind = "an optimiser state, not a checkpoint"
        raise CheckpointError(
            f"{path} is {kind} (its first 8 bytes give a header of {n} bytes); pass a run "
            "folder or its model/*.safetensors (where it is a checkpoint of a run, delete it "
            "and use an earlier checkpoint)"
        )
    if 8 + n > size:
        raise CheckpointError(
            f"checkpoint {path} is truncated ({size} bytes, its header alone needs {8 + n}): "
            "it was not written to the end; delete it and use an earlier checkpoint"
        )
    try:
        header = json.loads(data[8 : 8 + n])
        meta = header.get("__metadata__") or {}
        ends = [int(v["data_offsets"][1]) for k, v in header.items() if k != "__metadata__"]
    except (ValueError, TypeError, KeyError, AttributeError, IndexError):
        raise CheckpointError(
            f"checkpoint {path} is corrupt (its header is not valid safetensors JSON); "
            "delete it and use an earlier checkpoint"
        ) from None
    need = 8 + n + max(ends, default=0)
    if need > size:
        raise CheckpointError(
            f"checkpoint {path} is truncated ({size} bytes of {need}): it was not written to "
            "the end; delete it and use an earlier checkpoint"
        )
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path} is a safetensors file but not an EgoNav checkpoint (no "
            f"'{CHECKPOINT_FORMAT}' metadata); pass a checkpoint written by egonav-train"
        )
    if meta.get("format_version") != str(FORMAT_VERSION):
        raise CheckpointError(
            f"checkpoint {path} has format version {meta.get('format_version')!r}; this "
            f"toolkit reads version {FORMAT_VERSION}: use the toolkit version that wrote it"
        )
    return {str(k): str(v) for k, v in meta.items()}


def load_checkpoint(
    path: str | Path,
    *,
    expected_config: ModelConfig | None = None,
    kind: str | None = None,
) -> Checkpoint:
    """Read and verify a checkpoint (weights on the CPU).

    expected_config: refuse a checkpoint trained with another config, naming the difference;
    kind: refuse one of another kind (`vae` where a diffusion model is wanted).
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {p} does not exist") from None
    except IsADirectoryError:
        raise CheckpointError(f"{p} is a folder; pass the checkpoint file inside it") from None
    meta = _read_header(p, data)
    try:
        tensors = st_load(data)
    except Exception as exc:  # safetensors raises its own error types
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(
            f"checkpoint {p} is corrupt ({msg}); delete it and use an earlier checkpoint"
        ) from None
    if _tensor_digest(tensors) != meta.get("tensor_sha256"):
        raise CheckpointError(
            f"checkpoint {p} is corrupt (its weights do not match their SHA-256); delete it "
            "and use an earlier checkpoint"
        )
    try:
        config = ModelConfig.from_dict(json.loads(meta["config"]))
        normalizers = {
            k: Normalizer.from_dict(v) for k, v in json.loads(meta["normalizers"]).items()
        }
        step, ema_updates = int(meta["step"]), int(meta["ema_updates"])
        extra = json.loads(meta["extra"])
        has_ema = meta["has_ema"] == "True"
    except (KeyError, ValueError, ConfigError) as exc:
        raise CheckpointError(
            f"checkpoint {p} has a bad record ({str(exc).splitlines()[0]}); it was written by "
            "another version or damaged: use an earlier checkpoint"
        ) from None
    if kind is not None and meta.get("kind") != kind:
        raise CheckpointError(
            f"checkpoint {p} holds a {meta.get('kind')!r} model, not a {kind!r}; pass a "
            f"{kind} checkpoint"
        )
    if expected_config is not None:
        diff = expected_config.diff(config)
        if diff:
            more = f" (and {len(diff) - 1} more)" if len(diff) > 1 else ""
            raise CheckpointError(
                f"checkpoint {p} was trained with another config: {diff[0]} (wanted != "
                f"checkpoint){more}; load it with its own config or start a new run"
            )
    model = {k.removeprefix("model/"): v for k, v in tensors.items() if k.startswith("model/")}
    ema = {k.removeprefix("ema/"): v for k, v in tensors.items() if k.startswith("ema/")}
    return Checkpoint(
        path=p,
        kind=meta.get("kind", ""),
        config=config,
        model=model,
        ema=ema if has_ema else None,
        normalizers=normalizers,
        step=step,
        ema_updates=ema_updates,
        weights_sha256=meta["tensor_sha256"],
        has_optimizer=bool(meta.get("optimizer_sha256")),
        extra=extra if isinstance(extra, dict) else {},
    )


def load_optimizer_state(checkpoint: Checkpoint) -> dict[str, Any]:
    """The optimiser state saved with `checkpoint` (weights_only: no pickled code runs)."""
    opt = optimizer_path(checkpoint.path)
    want = _read_header(checkpoint.path, checkpoint.path.read_bytes()).get("optimizer_sha256")
    if not want:
        raise CheckpointError(
            f"checkpoint {checkpoint.path} was saved without an optimiser state; resume from "
            "its weights with a fresh optimiser"
        )
    try:
        blob = opt.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(
            f"the optimiser state {opt} of checkpoint {checkpoint.path} is missing; copy it "
            "along, or resume with a fresh optimiser"
        ) from None
    if hashlib.sha256(blob).hexdigest() != want:
        raise CheckpointError(
            f"the optimiser state {opt} does not belong to checkpoint {checkpoint.path} (a "
            "save was interrupted or the file is damaged); resume with a fresh optimiser"
        )
    import io

    try:
        state = torch.load(io.BytesIO(blob), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(
            f"the optimiser state {opt} cannot be read ({str(exc).splitlines()[0]})"
        ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"the optimiser state {opt} is not a state dict")
    return state


def load_into(module: nn.Module, state: Mapping[str, Tensor], what: str = "weights") -> None:
    """Load a state dict strictly; a missing, unexpected or mis-shaped tensor is one
    CheckpointError naming the first such key and the shapes."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        first = (
            f"{len(missing)} missing, e.g. {missing[0]}"
            if missing
            else f"{len(unexpected)} unexpected, e.g. {unexpected[0]}"
        )
        raise CheckpointError(
            f"the checkpoint's {what} do not fit this model ({first}); build the model from "
            "the checkpoint's own config"
        )
    for key, value in own.items():
        if tuple(state[key].shape) != tuple(value.shape):
            raise CheckpointError(
                f"the checkpoint's {what} do not fit this model: {key} has shape "
                f"{tuple(state[key].shape)}, the model {tuple(value.shape)}; build the model "
                "from the checkpoint's own config"
            )
    module.load_state_dict(dict(state), strict=True)
