"""Pictures of a visual memory for a person: panoramas (colour, depth, classes with a legend)
and the keyframes' point cloud from above with the trajectory, like the paper's Fig. 5."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..classes import CLASS_COLORS, CLASS_NAMES
from ..stages.pointcloud import PointCloud, backproject, voxel_downsample
from ..store import Dataset
from ..store.reads import DatasetReader, keyframe_from_row


def write_previews(dataset: str | Path, recording_id: str, count: int, out_dir: Path) -> list[Path]:
    """`count` panoramas spread over the recording, and the top view; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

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
        handles=[
            Patch(color=CLASS_COLORS[i] / 255, label=f"{i} {c}") for i, c in enumerate(CLASS_NAMES)
        ],
        loc="lower center",
        ncol=8,
        fontsize=8,
        frameon=False,
    )
    pano_path = out_dir / f"{recording_id}_panoramas.png"
    fig.savefig(pano_path, dpi=90, bbox_inches="tight")
    plt.close(fig)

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
    cloud = PointCloud.concat(clouds)
    fig, ax = plt.subplots(figsize=(9, 9))
    ax.scatter(
        cloud.points_m[:, 0], cloud.points_m[:, 1], s=0.3, c=CLASS_COLORS[cloud.classes] / 255.0
    )
    pos = frames["position_m"]
    ax.plot(pos[:, 0], pos[:, 1], color="tab:blue", lw=1.5, label="trajectory")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{recording_id}: keyframe points by class, from above")
    ax.legend(loc="upper left", fontsize=8)
    top_path = out_dir / f"{recording_id}_top.png"
    fig.savefig(top_path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return [pano_path, top_path]
