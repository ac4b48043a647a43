"""egonav-demo: the whole pipeline on a synthetic recording made on the spot."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import asdict
from pathlib import Path

import click
import numpy as np

from egonav_data.config import IngestConfig
from egonav_data.pipeline.build_vm import VmConfig, build_vm
from egonav_data.pipeline.ingest import ingest
from egonav_data.pipeline.preview import write_previews
from egonav_data.store.layout import load_frames, load_keyframes
from egonav_data.synth import SynthConfig, write_synthetic_recording

from .common import EXIT_FAILED, handle_errors, parse_resolution


def plot_trajectory(
    frames: dict[str, np.ndarray], keyframes: dict[str, np.ndarray], path: Path
) -> None:
    """Top view of the 20 Hz trajectory with the keyframes' camera positions and headings."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = frames["position_m"]
    span = np.ptp(p[:, :2], axis=0) if len(p) else np.ones(2)
    width = 10.0
    height = float(np.clip(width * (span[1] + 2) / (span[0] + 2), 2.5, 10.0))
    fig, ax = plt.subplots(figsize=(width, height + 1.2))
    ax.plot(p[:, 0], p[:, 1], "-", lw=1, color="0.3", label="20 Hz frames")
    t_wc = keyframes["T_world_camera"]
    if len(t_wc):
        c = t_wc[:, :3, 3]
        fwd = t_wc[:, :3, 2]
        ax.quiver(
            c[:, 0],
            c[:, 1],
            fwd[:, 0],
            fwd[:, 1],
            color="tab:red",
            scale=25,
            width=0.003,
            label="keyframes (camera heading)",
        )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.18), ncol=2, fontsize=8, frameon=False)
    ax.set_title("Trajectory in the world frame, top view")
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "-o",
    "--output",
    default=Path("demo_out"),
    show_default=True,
    type=click.Path(path_type=Path),
    help="Folder for the recording and dataset.",
)
@click.option("--duration", default=30.0, show_default=True, type=float, help="Seconds.")
@click.option("--resolution", default="424x240", show_default=True, help="WIDTHxHEIGHT.")
@click.option(
    "--seed",
    default=2,
    show_default=True,
    type=int,
    help="Scene seed (the default walk has a fork and stairs in its 30 s).",
)
@handle_errors
def main(output: Path, duration: float, resolution: str, seed: int) -> None:
    """Make a synthetic walk, ingest it, build its visual memory, and summarise.

    Writes OUTPUT/recordings/walk_seed<SEED>.mcap with its ground-truth sidecar and two
    pictures (.top.png: the scene from above; .frames.png: camera frames), OUTPUT/dataset/
    (frames, keyframes, panoramas), OUTPUT/trajectory.png and OUTPUT/previews/ (panoramas and
    the point cloud from above).
    """
    width, height = parse_resolution(resolution)
    rec_dir = output / "recordings"
    rec_dir.mkdir(parents=True, exist_ok=True)
    rec = rec_dir / f"walk_seed{seed}.mcap"
    t0 = time.perf_counter()
    spec = SynthConfig(duration_s=duration, width=width, height=height, seed=seed)
    click.echo(
        f"[1/3] synthetic recording: {duration:g} s walk, {width}x{height} RGB-D at "
        f"{spec.rgbd_hz:g} Hz, poses at {spec.pose_hz:g} Hz -> {rec}"
    )
    sidecar = Path(str(rec) + ".json")
    if (
        rec.exists()
        and sidecar.exists()
        and json.loads(sidecar.read_text()).get("config") == asdict(spec)
    ):
        click.echo(
            f"      {rec.stat().st_size / 1e6:.1f} MB, made by an earlier run with the same "
            "settings: reused"
        )
    else:
        write_synthetic_recording(rec, spec, preview=3)
        click.echo(f"      {rec.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s")
    t1 = time.perf_counter()
    dataset = output / "dataset"
    click.echo(f"[2/3] egonav-ingest {rec} -o {dataset} --force")
    report = ingest([rec], dataset, IngestConfig(), force=True, progress=sys.stderr.isatty())
    t2 = time.perf_counter()
    click.echo(report.summary())
    if not report.ok:
        sys.exit(EXIT_FAILED)
    frames = load_frames(dataset)
    kfs = load_keyframes(dataset)
    p = frames["position_m"]
    path_m = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
    speed = np.linalg.norm(frames["velocity_mps"][:, :2], axis=1)
    click.echo(f"      ingest took {t2 - t1:.1f} s")
    click.echo(
        f"dataset: {len(p)} frames at 20 Hz over {path_m:.1f} m, mean walking speed "
        f"{speed.mean():.2f} m/s, {len(kfs['t_ns'])} keyframes "
        f"({len(kfs['t_ns']) / max(duration, 1e-9):.2f} per s)"
    )
    plot = output / "trajectory.png"
    plot_trajectory(frames, kfs, plot)
    click.echo(
        f"[3/3] egonav-build-vm {dataset} --segmenter groundtruth --force "
        f"(previews in {output / 'previews'})"
    )
    t3 = time.perf_counter()
    vm = build_vm(
        dataset, VmConfig(segmenter="groundtruth"), force=True, progress=sys.stderr.isatty()
    )
    click.echo(vm.summary())
    if not vm.ok:
        sys.exit(EXIT_FAILED)
    pictures = write_previews(dataset, vm.recordings[0].recording_id, 3, output / "previews")
    click.echo(f"      visual memory took {time.perf_counter() - t3:.1f} s")
    click.echo(
        f"plots: {plot}, {rec}.top.png (the scene), {rec}.frames.png (camera frames), "
        f"{', '.join(str(p) for p in pictures)} (panoramas, point cloud)"
    )
