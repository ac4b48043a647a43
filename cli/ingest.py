"""egonav-ingest: recordings into a dataset (frames + keyframes)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from egonav_data.config import FLOOR_UP, WORLD_UP_AXES, IngestConfig
from egonav_data.pipeline.ingest import ingest

from .common import EXIT_FAILED, EXIT_USAGE, fail, handle_errors, parse_settings, parse_topics


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("sources", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Dataset folder (made if new; a re-run adds to it).",
)
@click.option(
    "--config",
    "config_file",
    type=click.Path(path_type=Path),
    help="TOML file with an [ingest] table (see docs/ingest.md).",
)
@click.option(
    "--topic",
    "topics",
    multiple=True,
    metavar="ROLE=TOPIC",
    help="Use TOPIC for ROLE (pose, color, depth, color_info, depth_info, semantic, "
    "joints). Repeatable.",
)
@click.option(
    "--max-gap",
    type=float,
    metavar="SECONDS",
    help="A pause in the pose stream longer than this ends a segment (max_gap_s; 0.25).",
)
@click.option(
    "--image-tolerance",
    type=float,
    metavar="SECONDS",
    help="A keyframe takes the depth image nearest its time if within this "
    "(image_tolerance_s; 0.05).",
)
@click.option(
    "--pose-frame",
    metavar="FRAME",
    help="For tf poses: the child frame that is the wearer's body (pose_frame; default: the "
    "leaf of the tf tree).",
)
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="KEY=VALUE",
    help="Any [ingest] setting, e.g. --set color_depth_tolerance_s=0.04, --set "
    "intrinsics=525,525,319.5,239.5, --set pose_only=true. Repeatable; over --config.",
)
@click.option(
    "--world-up",
    type=click.Choice([*WORLD_UP_AXES, "x", "y", "z", FLOOR_UP]),
    help="Axis of the pose source's world that points up, e.g. -y for 7-Scenes (TUM is +z); "
    "floor: level the world by the floor in the depth images (a SLAM world, a tilted one). "
    "A recording whose depth images put the floor on another axis fails, naming the axis "
    "(--set world_up_check=warn: ingest it as it is, with a warning).",
)
@click.option(
    "--workers",
    default=1,
    show_default=True,
    type=click.IntRange(1, 256),
    help="Recordings ingested in parallel processes.",
)
@click.option(
    "--shard",
    metavar="I/N",
    help="Take every N-th recording starting at I (0-based), for job arrays.",
)
@click.option("--force", is_flag=True, help="Redo recordings already in the dataset.")
@click.option(
    "--split",
    type=click.Choice(["train", "val", "test", "none"], case_sensitive=False),
    help="Record this split for every recording (over a synthetic sidecar's; none clears "
    "it). Changing it on a recording already done rewrites its marker only.",
)
@click.option("--pose-only", is_flag=True, help="Ingest trajectories alone (no images needed).")
@click.option(
    "--static-pose",
    is_flag=True,
    help="The recording has no pose: the camera stood still at the origin.",
)
@click.option(
    "--time-source",
    type=click.Choice(["header", "log"]),
    help="Message time: header.stamp (default) or the log time.",
)
@click.option(
    "--verify-checksums",
    is_flag=True,
    help="Check every MCAP chunk's CRC (decompresses all images; slower). A check only: "
    "recordings already done are skipped (--force checks them again).",
)
@click.option(
    "--report",
    type=click.Path(path_type=Path),
    help="Also write the full report as JSON to this file.",
)
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def main(
    sources: tuple[Path, ...],
    output: Path,
    config_file: Path | None,
    topics: tuple[str, ...],
    max_gap: float | None,
    image_tolerance: float | None,
    pose_frame: str | None,
    settings: tuple[str, ...],
    world_up: str | None,
    workers: int,
    shard: str | None,
    force: bool,
    split: str | None,
    pose_only: bool,
    static_pose: bool,
    time_source: str | None,
    verify_checksums: bool,
    report: Path | None,
    quiet: bool,
) -> None:
    """Ingest SOURCES (recording files or folders of them) into the dataset at OUTPUT.

    Reads MCAP, ROS 1 bags (rs-record too), ROS 2 bag folders, TUM RGB-D and 7-Scenes folders,
    TUM trajectories and ETH/UCY tracks. Recordings already ingested with the same source and
    config are skipped. Exit 0 when every recording is done, 1 when any failed, 2 on a bad
    invocation (a source that does not exist, among others: nothing is written), 130 when
    interrupted (Ctrl-C, SIGTERM; re-run to finish). See docs/ingest.md.
    """
    missing = [s for s in sources if not s.exists()]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        fail(
            f"source {str(missing[0])!r}{more} does not exist; check the path (nothing was "
            "written)",
            EXIT_USAGE,
        )
    cfg = IngestConfig.from_toml(config_file) if config_file else IngestConfig()
    # over the file: --set, then the options of their own
    changes: dict[str, object] = parse_settings(
        settings, IngestConfig, {"topics": "--topic ROLE=TOPIC"}
    )
    if max_gap is not None:
        changes["max_gap_s"] = max_gap
    if image_tolerance is not None:
        changes["image_tolerance_s"] = image_tolerance
    if pose_frame is not None:
        changes["pose_frame"] = pose_frame
    if topics:
        changes["topics"] = {**cfg.topics, **parse_topics(topics)}
    if world_up:
        changes["world_up"] = world_up
    if pose_only:
        changes["pose_only"] = True
    if static_pose:
        changes["static_pose"] = True
    if time_source:
        changes["time_source"] = time_source
    if verify_checksums:
        changes["verify_checksums"] = True
    if changes:
        cfg = IngestConfig.from_dict({**cfg.to_dict(), **changes})
    result = ingest(
        sources,
        output,
        cfg,
        workers=workers,
        shard=shard,
        force=force,
        progress=not quiet and sys.stderr.isatty(),
        split=split,
    )
    click.echo(result.summary())
    if report:
        report.write_text(
            json.dumps(
                {
                    "dataset": result.dataset,
                    "totals": result.totals(),
                    "recordings": [r.as_dict() for r in result.recordings],
                },
                indent=2,
            )
        )
    if not result.ok:
        sys.exit(EXIT_FAILED)


if __name__ == "__main__":
    main()
