"""egonav-synth: a synthetic recording that looks like the real thing."""

from __future__ import annotations

import time
from pathlib import Path

import click

from egonav_data.recording.writers import FORMATS
from egonav_data.synth import SPLITS, SynthConfig, write_synthetic_recording

from .common import handle_errors, parse_resolution

_SUFFIXES = {".mcap": "mcap", ".bag": "ros1-bag"}


def _format_for(output: Path, fmt: str | None) -> str:
    """The container from --format, or from OUTPUT's suffix; a mismatch is a usage error."""
    implied = _SUFFIXES.get(output.suffix.lower(), "ros2-bag")
    if fmt is None:
        return implied
    if fmt != implied:
        want = {"mcap": "FILE.mcap", "ros1-bag": "FILE.bag"}.get(fmt, "a folder name")
        raise click.BadParameter(
            f"--format {fmt} does not fit {str(output)!r}; name it {want} or leave --format out",
            param_hint="--format",
        )
    return fmt


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="The recording: FILE.mcap, FILE.bag, or a folder for --format ros2-bag.",
)
@click.option(
    "--seed",
    default=0,
    show_default=True,
    type=click.IntRange(0, None),
    help="Scene seed; with --split it picks the scene.",
)
@click.option("--duration", default=30.0, show_default=True, type=float, help="Seconds.")
@click.option("--resolution", default="848x480", show_default=True, help="WIDTHxHEIGHT.")
@click.option(
    "--split",
    type=click.Choice(SPLITS),
    default="train",
    show_default=True,
    help="Scenes of each split come from disjoint seeds.",
)
@click.option(
    "--format",
    "fmt",
    type=click.Choice(FORMATS),
    default=None,
    help="Container; default from OUTPUT: .mcap, .bag (ROS 1), else a ROS 2 bag folder.",
)
@click.option("--rgbd-hz", default=15.0, show_default=True, type=float, help="15 to 30.")
@click.option("--pose-hz", default=200.0, show_default=True, type=float, help="Odometry rate.")
@click.option(
    "--outdoor-share",
    default=0.4,
    show_default=True,
    type=float,
    help="Share of outdoor stretches (paths, plazas) in the route, 0 to 1.",
)
@click.option(
    "--drift",
    default=0.0,
    show_default=True,
    type=float,
    help="Odometry drift, m per square-root second (0: the truth).",
)
@click.option("--joints", is_flag=True, help="Also write leg joint states (/joint_states).")
@click.option("--no-depth-noise", is_flag=True, help="Perfect depth (for checks).")
@click.option("--no-semantic", is_flag=True, help="Leave out the ground-truth class topic.")
@click.option(
    "--threads",
    default=0,
    show_default=True,
    type=click.IntRange(0, 256),
    help="Ray-casting threads (0: all cores).",
)
@click.option(
    "--preview",
    "preview",
    default=0,
    is_flag=False,
    flag_value=4,
    type=click.IntRange(0, 12),
    help="Also write OUTPUT.top.png (the scene from above) and OUTPUT.frames.png with N "
    "camera frames (--preview alone: 4).",
)
@handle_errors
def main(
    output: Path,
    seed: int,
    duration: float,
    resolution: str,
    split: str,
    fmt: str | None,
    rgbd_hz: float,
    pose_hz: float,
    outdoor_share: float,
    drift: float,
    joints: bool,
    no_depth_noise: bool,
    no_semantic: bool,
    threads: int,
    preview: int,
) -> None:
    """Write a synthetic walk: MCAP (ROS 2 CDR) by default, with realsense-ros topics,
    200 Hz odometry, RGB-D, /tf_static and ground-truth classes, and OUTPUT.json beside it
    with the truth (scene, route, branch choices, seed). Same settings, same bytes."""
    width, height = parse_resolution(resolution)
    fmt = _format_for(output, fmt)
    cfg = SynthConfig(
        duration_s=duration,
        width=width,
        height=height,
        rgbd_hz=rgbd_hz,
        pose_hz=pose_hz,
        seed=seed,
        split=split,
        outdoor_share=outdoor_share,
        depth_noise=not no_depth_noise,
        drift_m_per_sqrt_s=drift,
        joints=joints,
        semantic=not no_semantic,
        threads=threads,
    )
    t0 = time.perf_counter()
    truth = write_synthetic_recording(output, cfg, fmt, preview=preview)
    forks = truth["branch_choices"]
    click.echo(
        f"{output}: {duration:g} s, {width}x{height} RGB-D at {rgbd_hz:g} Hz, poses at "
        f"{pose_hz:g} Hz, {split} scene {cfg.world_seed}, {len(forks)} forks, "
        f"written in {time.perf_counter() - t0:.1f} s"
    )
    click.echo(f"truth: {output}.json")
    if preview:
        click.echo(f"preview: {output}.top.png, {output}.frames.png")


if __name__ == "__main__":
    main()
