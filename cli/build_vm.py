"""egonav-build-vm: segment the keyframes and render the visual-memory panoramas."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from egonav_data.pipeline.build_vm import VmConfig, build_vm
from egonav_data.stages.semantics import SEGMENTERS, SHIPPED_MAPS

from .common import EXIT_FAILED, handle_errors


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option(
    "--segmenter",
    type=click.Choice(list(SEGMENTERS)),
    default="geometric",
    show_default=True,
    help="; ".join(f"{k}: {v.description}" for k, v in SEGMENTERS.items()) + ".",
)
@click.option(
    "--model",
    type=click.Path(dir_okay=False, path_type=Path),
    help="The model file of --segmenter torchscript or onnx (see docs/vm.md to export one).",
)
@click.option(
    "--label-map",
    default="",
    help=f"The model's label map: a JSON file, or a shipped one ({', '.join(SHIPPED_MAPS)}, "
    "the default).",
)
@click.option(
    "--device",
    default="cpu",
    show_default=True,
    help="Where the model of --segmenter torchscript or onnx runs: cpu, cuda, cuda:1, ...",
)
@click.option(
    "--voxel",
    "voxel_m",
    default=0.05,
    show_default=True,
    type=float,
    help="The largest thinning cell (m), reached far from the body (0: keep every point).",
)
@click.option(
    "--cell-deg",
    "cell_deg",
    default=0.7,
    show_default=True,
    type=float,
    help="Thinning cells as this many degrees of arc at their distance band's nearest "
    "distance to the body (0: keep every point). See docs/vm.md.",
)
@click.option(
    "--no-fill-holes",
    is_flag=True,
    help="Leave a panorama's under-sampling holes inside a surface empty.",
)
@click.option("--force", is_flag=True, help="Redo recordings whose panoramas exist.")
@click.option(
    "--workers",
    default=1,
    show_default=True,
    type=click.IntRange(1, 256),
    help="Parallel processes: recordings at once; with fewer recordings than workers, a "
    "recording's frames split into ranges (20 s or more each) built side by side.",
)
@click.option(
    "--preview",
    default=0,
    is_flag=False,
    flag_value=4,
    type=click.IntRange(0, 24),
    help="Write DATASET/previews/<id>_panoramas.png (N panoramas; alone: 4) and "
    "<id>_top.png (the point cloud from above with the trajectory).",
)
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def main(
    dataset: Path,
    segmenter: str,
    model: Path | None,
    label_map: str,
    device: str,
    voxel_m: float,
    cell_deg: float,
    no_fill_holes: bool,
    force: bool,
    workers: int,
    preview: int,
    quiet: bool,
) -> None:
    """Label every keyframe of DATASET with the 8 classes and write a (5, 180, 360) panorama
    for every 20 Hz frame into DATASET/vm/ (layout and classes: docs/vm.md). Recordings
    without keyframes (pose only) have nothing to build and are counted apart; a dataset of
    nothing but those is refused (exit 2: no visual memory can be made from it). Exit 0 when
    every recording is done, skipped or has nothing to build, 1 when any failed, 130 when
    interrupted (re-run to finish)."""
    report = build_vm(
        dataset,
        VmConfig(
            segmenter=segmenter,
            model=str(model) if model else "",
            label_map=label_map,
            device=device,
            voxel_m=voxel_m,
            cell_deg=cell_deg,
            fill_holes=not no_fill_holes,
        ),
        force=force,
        progress=not quiet and sys.stderr.isatty(),
        workers=workers,
    )
    click.echo(report.summary())
    if preview:
        from egonav_data.pipeline.preview import write_previews

        for r in report.recordings:
            if r.status in ("done", "skipped"):
                files = write_previews(dataset, r.recording_id, preview, dataset / "previews")
                click.echo(f"preview: {', '.join(str(f) for f in files)}")
    if not report.ok:
        sys.exit(EXIT_FAILED)


if __name__ == "__main__":
    main()
