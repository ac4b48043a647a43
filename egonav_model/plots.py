"""The evaluation's pictures (PNG, matplotlib's Agg backend: no display needed).

- `samples.png`: the samples of a few windows over the VM's points from above (the paper's
  Fig. 5): past in blue, the recorded future in green, samples in orange; windows picked to
  show a fork (the widest spread of sample end points), stairs (the largest height change of
  the future) and a turn (the largest change of heading).
- `future_panoramas.png`: the panorama at t and the decoded future panoramas along one sample
  (Fig. 6), for a model that predicts future latents.
- `curves.png`: the share of samples not yet collided, and the best sample's error, by time
  into the future, one line a model.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from numpy.typing import NDArray

from egonav_data import atomic_path

from . import metrics as M

if TYPE_CHECKING:
    from .evaluate import EvalEntry
    from .windows import Windows

__all__ = ["pick_windows", "write_eval_plots"]

_CLASS_COLOURS = {
    0: "#c8c8c8",  # floor
    1: "#8c6d31",  # stair
    2: "#4a4a4a",  # wall
    3: "#d62728",  # obstacle
    4: "#2ca02c",  # terrain
}


_TITLES = {
    "fork": "widest spread of samples",
    "stairs": "largest height change",
    "turn": "sharpest turn",
}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _heading_change(truth: NDArray[np.float32]) -> NDArray[np.float64]:
    """(N,) radians between the first and the last tenth of each future's direction."""
    n = truth.shape[1]
    a = truth[:, max(1, n // 10), :2] - truth[:, 0, :2]
    b = truth[:, -1, :2] - truth[:, -1 - max(1, n // 10), :2]
    ang = np.arctan2(b[:, 1], b[:, 0]) - np.arctan2(a[:, 1], a[:, 0])
    return np.abs((ang + np.pi) % (2 * np.pi) - np.pi)


def pick_windows(truth: NDArray[np.float32], samples: NDArray[np.float32]) -> dict[str, int]:
    """Window indices that show a fork (sample end points spread widest), stairs (largest
    height change of the future) and a turn (largest heading change), each chosen once."""
    spread = samples[:, :, -1, :2].std(axis=1).sum(axis=-1)
    rise = np.abs(truth[:, -1, 2] - truth[:, 0, 2])
    turn = _heading_change(truth)
    picks: dict[str, int] = {}
    for name, score in (("fork", spread), ("stairs", rise), ("turn", turn)):
        for i in np.argsort(-score, kind="stable"):
            if int(i) not in picks.values():
                picks[name] = int(i)
                break
    return picks


def _samples_figure(
    path: Path,
    ref: Windows,
    keep: dict[str, NDArray[Any]],
    picks: dict[str, int],
    model: str,
) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(picks), figsize=(5.2 * len(picks), 5.2))
    axes = np.atleast_1d(axes)
    for ax, (what, i) in zip(axes, picks.items(), strict=True):
        pano = ref.batch([int(keep["row"][i])])["panorama"][0]
        for cls, colour in _CLASS_COLOURS.items():
            pts = M.panorama_points(pano, classes=(cls,))
            near = pts[np.linalg.norm(pts[:, :2], axis=1) < 8.0]
            if cls == 0:  # the floor is everywhere: thin it for the eye
                near = near[:: max(1, len(near) // 4000)]
            ax.scatter(near[:, 0], near[:, 1], s=2, c=colour, linewidths=0, alpha=0.6)
        for k, sample in enumerate(keep["pos"][i]):
            ax.plot(sample[:, 0], sample[:, 1], "-", color="tab:orange", lw=0.8, alpha=0.7,
                    label="samples" if k == 0 else None)  # fmt: skip
        past, truth = keep["past"][i], keep["truth"][i]
        ax.plot(past[:, 0], past[:, 1], "-", color="tab:blue", lw=2, label="past")
        ax.plot(truth[:, 0], truth[:, 1], "-", color="tab:green", lw=2, label="recorded future")
        ax.plot([0], [0], "k^", ms=7)
        lim = max(3.0, float(np.abs(np.concatenate([truth, past])[:, :2]).max()) + 1.0)
        ax.set_xlim(-lim * 0.5, lim)
        ax.set_ylim(-lim * 0.75, lim * 0.75)
        ax.set_aspect("equal", adjustable="box")
        key = ref.recordings[int(keep["rec"][i])].key
        title = _TITLES[what]
        ax.set_title(f"{title}: {key.recording_id} frame {int(keep['frame'][i])}", fontsize=9)
        ax.set_xlabel("x forward (m)")
        ax.set_ylabel("y left (m)")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle(f"{model}: samples over the visual memory, from above (ego frame at t)")
    _save(fig, path, plt)


def _save(fig: Any, path: Path, plt: Any) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


def _future_panoramas_figure(
    path: Path, ref: Windows, keep: dict[str, NDArray[Any]], i: int, entry: EvalEntry, seed: int
) -> bool:
    pred = entry.predictor
    if not pred.config.predict_latents or pred.vae is None:
        return False
    batch = ref.batch([int(keep["row"][i])])
    past_steps = pred.config.past_steps
    gen = torch.Generator().manual_seed(seed)
    _, latents = pred.sample_ego(
        batch["past"][:, -past_steps:], batch["panorama"], 1, entry.sampler, generator=gen
    )
    assert latents is not None
    f = latents.shape[2]
    steps = sorted({0, f // 4, f // 2, 3 * f // 4, f - 1})
    z = torch.from_numpy(latents[0, 0, steps]).to(pred.device)
    decoded = pred.vae.decode(z).cpu().numpy()
    rows = [("at t (recorded)", batch["panorama"][0])]
    dt = 1.0 / pred.config.rate_hz
    rows += [
        (f"t + {(s + 1) * dt:.2f} s (decoded)", d) for s, d in zip(steps, decoded, strict=True)
    ]
    plt = _pyplot()
    fig, axes = plt.subplots(len(rows), 2, figsize=(11, 1.9 * len(rows)))
    for (title, pano), (ax_rgb, ax_cls) in zip(rows, axes, strict=True):
        ax_rgb.imshow(np.moveaxis(pano[:3], 0, -1))
        ax_cls.imshow(pano[4], cmap="tab10", vmin=0, vmax=9, interpolation="nearest")
        ax_rgb.set_ylabel(title, fontsize=8)
        for ax in (ax_rgb, ax_cls):
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_title("RGB")
    axes[0, 1].set_title("classes")
    fig.suptitle(f"{entry.name}: the visual memory along one sample")
    _save(fig, path, plt)
    return True


def curves_figure(
    path: Path, curves: list[tuple[str, NDArray[np.float64], NDArray[np.float64]]], dt_s: float
) -> None:
    """curves.png: for each (name, share of samples not yet collided, best sample's error in
    m), both by time into the future."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for name, cfs, err in curves:
        t = (np.arange(len(cfs)) + 1) * dt_s
        a.plot(t, cfs, label=name)
        b.plot(t, err, label=name)
    a.set_xlabel("time into the future (s)")
    a.set_ylabel("share of samples not yet collided")
    a.set_ylim(0, 1.02)
    b.set_xlabel("time into the future (s)")
    b.set_ylabel("error of the best sample (m)")
    a.legend(fontsize=8)
    b.legend(fontsize=8)
    _save(fig, path, plt)


def write_eval_plots(
    out: Path,
    ref: Windows,
    keep: dict[str, NDArray[Any]],
    show: EvalEntry,
    entries: list[EvalEntry],
    dt_s: float,
    seed: int,
) -> list[str]:
    """The evaluation's PNGs into `out`; returns their paths."""
    files = []
    picks = pick_windows(keep["truth"], keep["pos"])
    _samples_figure(out / "samples.png", ref, keep, picks, show.name)
    files.append(str(out / "samples.png"))
    carrier = next((e for e in entries if e.predictor.config.predict_latents), None)
    if carrier is not None and _future_panoramas_figure(
        out / "future_panoramas.png", ref, keep, picks["fork"], carrier, seed
    ):
        files.append(str(out / "future_panoramas.png"))
    n = len(keep["truth"])
    curves = [
        (e.name, e.cfs_curve / n, e.error_curve / n)
        for e in entries
        if e.cfs_curve is not None and e.error_curve is not None
    ]
    curves_figure(out / "curves.png", curves, dt_s)
    files.append(str(out / "curves.png"))
    return files
