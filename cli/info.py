"""egonav-info: a look inside a recording or a dataset, writing nothing (but --plot's file)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from egonav_data.config import IngestConfig
from egonav_data.pipeline.info import InputError, RecordingInfo, describe, input_kind

from .common import EXIT_FAILED, EXIT_USAGE, fail, handle_errors, parse_topics


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="One JSON document (see docs/info.md).")
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    help="A dataset: draw every recording's trajectory from above to this file (.png, .pdf, .svg).",
)
@click.option(
    "--quick",
    is_flag=True,
    help="A recording: counts from the container's index, no pass over the messages (no rates).",
)
@click.option(
    "--config",
    "config_file",
    type=click.Path(path_type=Path),
    help="A recording: the [ingest] TOML the role dry run uses (as egonav-ingest --config).",
)
@click.option(
    "--topic",
    "topics",
    multiple=True,
    metavar="ROLE=TOPIC",
    help="A recording: map a role for the dry run, as egonav-ingest --topic. Repeatable.",
)
@click.option("--pose-only", is_flag=True, help="A recording: dry run as ingest --pose-only.")
@click.option("--static-pose", is_flag=True, help="A recording: dry run as ingest --static-pose.")
@handle_errors
def main(
    path: Path,
    as_json: bool,
    plot: Path | None,
    quick: bool,
    config_file: Path | None,
    topics: tuple[str, ...],
    pose_only: bool,
    static_pose: bool,
) -> None:
    """Describe PATH: a recording (any format egonav-ingest reads), a folder of recordings,
    or a dataset.

    A recording: its topics with types, counts and rates, and the roles egonav-ingest would
    choose (a dry run of the same selection; nothing is written). A dataset: each recording's
    split, duration, distance walked, median speed, keyframes, panoramas and their fill, and
    the settings it was built with. Exit 0 when everything could be read, 1 when some
    recording could not, 2 when PATH is none of these or an option does not fit it.
    """
    cfg = IngestConfig.from_toml(config_file) if config_file else IngestConfig()
    changes: dict[str, object] = {}
    if topics:
        changes["topics"] = {**cfg.topics, **parse_topics(topics)}
    if pose_only:
        changes["pose_only"] = True
    if static_pose:
        changes["static_pose"] = True
    if changes:
        cfg = IngestConfig.from_dict({**cfg.to_dict(), **changes})
    try:
        kind = input_kind(path)
    except InputError as exc:
        fail(str(exc), EXIT_USAGE)
        return
    recording_only = [
        flag
        for flag, given in (
            ("--quick", quick),
            ("--config", config_file is not None),
            ("--topic", bool(topics)),
            ("--pose-only", pose_only),
            ("--static-pose", static_pose),
        )
        if given
    ]
    if kind == "dataset" and recording_only:
        fail(f"{recording_only[0]} is for a recording; {str(path)!r} is a dataset", EXIT_USAGE)
    if plot is not None and kind != "dataset":
        fail(
            f"--plot draws a dataset's trajectories; {str(path)!r} is a {kind}, not a dataset: "
            "ingest it first (egonav-ingest --pose-only needs the poses alone)",
            EXIT_USAGE,
        )
    info = describe(path, cfg, scan=not quick)
    doc = info.as_dict()
    if plot is not None:
        from egonav_data.pipeline.preview import plot_trajectories

        doc["plot"] = str(plot_trajectories(path, plot))
    if as_json:
        click.echo(json.dumps(doc, indent=2))
    else:
        click.echo(info.summary())
        if plot is not None:
            click.echo(f"\ntrajectories: {plot}")
    if not isinstance(info, RecordingInfo) and info.problems:
        sys.exit(EXIT_FAILED)


if __name__ == "__main__":
    main()
