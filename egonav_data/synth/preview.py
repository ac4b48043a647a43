"""Pictures of a synthetic recording for a person: the scene from above with the route and
its forks, and a few camera frames (colour, depth, classes with a legend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..classes import CLASS_COLORS, CLASS_NAMES
from .walker import Walk
from .world import CELL_M, GRASS, INDOOR, PATH, PLAZA, STAIRS, World


def top_view(world: World, walk: Walk, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = np.full((*world.kind.shape, 3), 255, np.uint8)
    img[world.kind == INDOOR] = (215, 215, 220)
    img[world.kind == STAIRS] = (240, 200, 120)
    img[world.kind == PATH] = (200, 195, 185)
    img[world.kind == PLAZA] = (225, 215, 200)
    img[world.kind == GRASS] = (150, 200, 130)
    img[world.solid()] = (70, 70, 80)
    for t in world.things:
        img[world._thing_mask(t)] = CLASS_COLORS[t.cls]
    h, w = world.kind.shape
    extent = (
        world.origin[0],
        world.origin[0] + w * CELL_M,
        world.origin[1],
        world.origin[1] + h * CELL_M,
    )
    fig, ax = plt.subplots(figsize=(9, 9 * h / max(w, 1) + 0.8))
    ax.imshow(img, origin="lower", extent=extent, interpolation="nearest")
    ax.plot(walk.position_m[:, 0], walk.position_m[:, 1], color="tab:blue", lw=1.5, label="walk")
    for f in world.forks:
        for i, hd in enumerate(f.headings_rad):
            style = "-" if i == f.chosen else ":"
            ax.annotate(
                "",
                xy=(f.position[0] + 2.5 * np.cos(hd), f.position[1] + 2.5 * np.sin(hd)),
                xytext=f.position,
                arrowprops={"arrowstyle": "->", "ls": style, "color": "tab:red"},
            )
            ax.text(
                f.position[0] + 3.0 * np.cos(hd),
                f.position[1] + 3.0 * np.sin(hd),
                f"{f.probabilities[i]:.2f}",
                fontsize=7,
                color="tab:red",
            )
    ax.plot(*walk.position_m[0, :2], "o", color="tab:green", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Scene from above: walk, forks (branch probabilities; solid: taken)")
    ax.legend(loc="upper left", fontsize=8)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def frames_sheet(
    frames: list[tuple[float, NDArray[np.uint8], NDArray[np.float32], NDArray[np.uint8]]],
    path: Path,
) -> None:
    """Rows of (time, colour, depth, classes) with a class legend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    n = len(frames)
    fig, axes = plt.subplots(n, 3, figsize=(12, 2.6 * n + 0.6), squeeze=False)
    for row, (t, rgb, depth, labels) in enumerate(frames):
        axes[row, 0].imshow(rgb)
        axes[row, 0].set_ylabel(f"t = {t:.1f} s")
        shown = np.where(depth > 0, depth, np.nan)
        cmap = plt.get_cmap("turbo").with_extremes(bad="black")
        im = axes[row, 1].imshow(shown, cmap=cmap, vmin=0, vmax=10)
        axes[row, 2].imshow(CLASS_COLORS[labels])
        for ax in axes[row]:
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_title("colour")
    axes[0, 1].set_title("depth (m, black: no depth)")
    axes[0, 2].set_title("classes")
    fig.colorbar(im, ax=axes[:, 1].tolist(), shrink=0.6)
    handles = [
        Patch(color=CLASS_COLORS[i] / 255, label=f"{i} {name}")
        for i, name in enumerate(CLASS_NAMES)
    ]
    fig.legend(handles=handles, loc="lower center", ncol=8, fontsize=8, frameon=False)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
