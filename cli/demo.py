"""egonav-demo: the whole pipeline on synthetic recordings made on the spot: ingest, visual
memory, training, evaluation."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click
import numpy as np

from egonav_data.store.layout import load_frames, load_keyframes

from .common import handle_errors, parse_resolution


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
    help="Folder for the recordings, the dataset, the runs and the evaluation.",
)
@click.option("--duration", default=40.0, show_default=True, type=float, help="Seconds a walk.")
@click.option("--resolution", default="160x120", show_default=True, help="WIDTHxHEIGHT.")
@click.option("--vae-steps", default=120, show_default=True, type=int, help="VAE steps.")
@click.option("--steps", default=1500, show_default=True, type=int, help="Diffusion steps.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def main(
    output: Path, duration: float, resolution: str, vae_steps: int, steps: int, quiet: bool
) -> None:
    """The whole pipeline at its smallest, in minutes on a laptop's CPU.

    Makes a training walk and a test walk (synthetic, with forks, doors and stairs), ingests
    them, builds their visual memory, trains the tiny panorama VAE and diffusion model (and
    the constant-velocity baseline), evaluates both on the test walk and prints the metrics
    table. The pictures: OUTPUT/eval/samples.png (predicted futures over the scene from above),
    future_panoramas.png, curves.png; OUTPUT/trajectory.png (the training walk and its
    keyframes). Started again, it reuses what it finished.
    """
    from .bench import BenchSize, run_synthetic

    width, height = parse_resolution(resolution)
    spec = BenchSize(
        "demo",
        {"train": (1, duration), "test": (1, max(duration * 0.75, 12.0))},
        (width, height),
        "tiny",
        vae_steps=vae_steps,
        steps={"default": steps, "cv": 0},
        eval_stride=20,
        sampler_windows=0,
    )
    t0 = time.perf_counter()
    command = f"egonav-demo -o {output}"
    _, results = run_synthetic(
        output, spec, ["diffusion", "cv"], 1, not quiet and sys.stderr.isatty(), command
    )
    dataset = output / "dataset"
    frames, kfs = load_frames(dataset), load_keyframes(dataset)
    plot_trajectory(frames, kfs, output / "trajectory.png")
    eval_dir = output / "eval"
    click.echo(
        f"pictures: {eval_dir / 'samples.png'} (predicted futures over the scene), "
        f"{eval_dir / 'future_panoramas.png'}, {eval_dir / 'curves.png'}, "
        f"{output / 'trajectory.png'}"
    )
    click.echo(f"done in {time.perf_counter() - t0:.0f} s; the tables: {results}")


if __name__ == "__main__":
    main()
