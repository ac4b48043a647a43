"""Pictures of a dataset for a person: panoramas (colour, depth, classes with a legend), the
keyframes' point cloud from above with the trajectory and a class legend, like the paper's
Fig. 5, and every recording's trajectory from above (pose-only datasets too)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from ..atomic import atomic_path
from ..classes import CLASS_COLORS, CLASS_NAMES
from ..errors import ConfigError, DatasetError
from ..stages.pointcloud import PointCloud, backproject, voxel_downsample
from ..store import Dataset
from ..store.reads import DatasetReader, keyframe_from_row

if TYPE_CHECKING:
    from matplotlib.figure import Figure

TRAJECTORY_SIZE_PX = (1000, 800)
"""(width, height) of `plot_trajectories`' picture."""
LEGEND_MAX = 20
"""Recordings named in a trajectory picture's legend; the rest are counted in one line."""


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def class_legend_handles(classes: Sequence[int] | None = None) -> list[Any]:
    """Legend patches `"<id> <name>"` in the class palette, for `classes` (all by default)."""
    from matplotlib.patches import Patch

    ids = range(len(CLASS_NAMES)) if classes is None else sorted({int(c) for c in classes})
    return [Patch(color=CLASS_COLORS[i] / 255, label=f"{i} {CLASS_NAMES[i]}") for i in ids]


def top_view_figure(cloud: PointCloud, position_m: NDArray[np.float64], title: str) -> Figure:
    """The point cloud from above coloured by class, the trajectory (N, 3) m over it, and a
    legend naming the trajectory and every class the cloud holds."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 9))
    ax.scatter(
        cloud.points_m[:, 0], cloud.points_m[:, 1], s=0.3, c=CLASS_COLORS[cloud.classes] / 255.0
    )
    (line,) = ax.plot(
        position_m[:, 0], position_m[:, 1], color="tab:blue", lw=1.5, label="trajectory"
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    present = np.unique(cloud.classes).tolist() if len(cloud) else []
    ax.legend(handles=[line, *class_legend_handles(present)], loc="upper left", fontsize=8)
    return fig


def write_previews(dataset: str | Path, recording_id: str, count: int, out_dir: Path) -> list[Path]:
    """`count` panoramas spread over the recording, and the top view; returns the files."""
    plt = _pyplot()
    ds = Dataset.open(dataset)
    reader = DatasetReader(ds)
    out_dir.mkdir(parents=True, exist_ok=True)
    frames = reader.frames(recording_id)
    n = len(frames["t_ns"])
    picks = np.unique(np.linspace(0, n - 1, max(count, 1)).round().astype(int))
    panos = reader.panoramas(recording_id, picks)
    fig, axes = plt.subplots(len(picks), 3, figsize=(15, 2.7 * len(picks) + 0.7), squeeze=False)
    for row, (fi, p) in enumerate(zip(picks, panos, strict=True)):
        axes[row, 0].imshow(np.transpose(p[:3], (1, 2, 0)))
        axes[row, 0].set_ylabel(
            f"frame {fi}\n{(frames['t_ns'][fi] - frames['t_ns'][0]) / 1e9:.1f} s"
        )
        depth = np.where(p[3] == 255, np.nan, p[3] / 255.0 * 10.0)
        im = axes[row, 1].imshow(depth, cmap="turbo", vmin=0, vmax=10)
        axes[row, 2].imshow(CLASS_COLORS[p[4]])
        for ax in axes[row]:
            ax.set_xticks([0, 90, 180, 270, 359], ["behind", "left", "ahead", "right", ""])
            ax.set_yticks([0, 90, 179], ["up", "horizon", "down"])
    axes[0, 0].set_title("colour")
    axes[0, 1].set_title("distance (m)")
    axes[0, 2].set_title("classes")
    fig.colorbar(im, ax=axes[:, 1].tolist(), shrink=0.6)
    fig.legend(
        handles=class_legend_handles(),
        loc="lower center",
        ncol=8,
        fontsize=8,
        frameon=False,
    )
    pano_path = out_dir / f"{recording_id}_panoramas.png"
    _save(plt, fig, pano_path, dpi=90, bbox_inches="tight")

    import pyarrow.parquet as pq

    kf = pq.read_table(ds.table_path("keyframes", recording_id))
    clouds = []
    for i in range(kf.num_rows):
        k = keyframe_from_row(kf, i, recording_id)
        labels = k.labels
        stride = max(1, round(k.camera.width / 212))
        clouds.append(
            voxel_downsample(
                backproject(k.depth_m, k.camera, k.t_world_camera, k.rgb, labels, 10.0, stride), 0.1
            )
        )
    fig = top_view_figure(
        PointCloud.concat(clouds),
        frames["position_m"],
        f"{recording_id}: keyframe points by class, from above",
    )
    top_path = out_dir / f"{recording_id}_top.png"
    _save(plt, fig, top_path, dpi=100, bbox_inches="tight")
    return [pano_path, top_path]


def _save(plt: Any, fig: Figure, path: Path, **options: Any) -> None:
    """A figure written whole or not at all (a PNG), then closed."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", **options)
    finally:
        plt.close(fig)


def plot_trajectories(
    dataset: str | Path | Dataset,
    path: str | Path,
    recording_ids: Sequence[str] | None = None,
) -> Path:
    """Every recording's trajectory from above, written whole or not at all to `path` (its
    suffix names the format: .png, .pdf, .svg, ...): one colour a recording, its start
    marked, segments drawn apart (never a line across a gap or between tracks), equal axes
    in metres, a legend of the ids. Needs only the frames: pose-only datasets too.
    TRAJECTORY_SIZE_PX gives a raster picture's size."""
    plt = _pyplot()
    reader = DatasetReader(dataset)
    ids = list(reader.recordings() if recording_ids is None else recording_ids)
    if not ids:
        raise DatasetError(
            f"dataset {str(reader.dataset.root)!r} holds no ingested recording; nothing to draw"
        )
    out = Path(path)
    fmt = out.suffix.lower().lstrip(".")
    dpi = 100
    fig = plt.figure(figsize=(TRAJECTORY_SIZE_PX[0] / dpi, TRAJECTORY_SIZE_PX[1] / dpi), dpi=dpi)
    kinds = fig.canvas.get_supported_filetypes()
    if fmt not in kinds:
        plt.close(fig)
        raise ConfigError(
            f"cannot draw to {str(out)!r}: its name must end in one of "
            + ", ".join(f".{k}" for k in sorted(kinds))
        )
    try:
        ax = fig.add_axes((0.08, 0.08, 0.64, 0.84))
        colors = _colors(len(ids))
        for k, rid in enumerate(ids):
            f = reader.frames(rid)
            x, y = _broken_at_segments(f["position_m"], f["segment_id"])
            label = rid if k < LEGEND_MAX else None
            ax.plot(x, y, "-", lw=1.5, color=colors[k], label=label)
            if len(f["position_m"]):
                ax.plot(*f["position_m"][0, :2], "o", ms=4, color=colors[k])
        if len(ids) > LEGEND_MAX:
            ax.plot([], [], " ", label=f"... and {len(ids) - LEGEND_MAX} more")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, lw=0.3, color="0.85")
        ax.set_title(f"{len(ids)} recording(s) from above (world frame; dot: start)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)
        with atomic_path(out) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi)
    finally:
        plt.close(fig)
    return out


def _colors(n: int) -> list[Any]:
    """n distinct colours: tab10, tab20, then evenly along turbo."""
    import matplotlib

    if n <= 10:
        return [matplotlib.colormaps["tab10"](i) for i in range(n)]
    if n <= 20:
        return [matplotlib.colormaps["tab20"](i) for i in range(n)]
    return [matplotlib.colormaps["turbo"](v) for v in np.linspace(0.05, 0.95, n)]


def _broken_at_segments(
    position_m: NDArray[np.float64], segment_id: NDArray[Any]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """x, y of (N, 3) positions with a NaN between segments, so that no line joins them."""
    if not len(position_m):
        return np.zeros(0), np.zeros(0)
    breaks = np.flatnonzero(segment_id[1:] != segment_id[:-1]) + 1
    x = np.insert(position_m[:, 0].astype(np.float64), breaks, np.nan)
    y = np.insert(position_m[:, 1].astype(np.float64), breaks, np.nan)
    return x, y
