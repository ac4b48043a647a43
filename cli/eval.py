"""egonav-eval: every model on the test split's windows, the paper's metrics, tables and plots."""

from __future__ import annotations

from pathlib import Path

import click

from .common import handle_errors


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "out_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="Folder for metrics.md, metrics.json, metrics.csv and the plots.",
)
@click.option(
    "--stride",
    type=int,
    default=20,
    show_default=True,
    help="Model steps between the evaluated windows (20 = one a second at 20 Hz).",
)
@click.option(
    "--samplers",
    default=None,
    help="Comma-separated samplers to evaluate for the models that have them (e.g. "
    "hybrid,ddpm,ddim); default: each model's own default.",
)
@click.option("--n-samples", type=int, default=15, show_default=True, help="Samples a window.")
@click.option(
    "--max-windows",
    type=int,
    default=None,
    help="At most this many windows for the metrics (the fork windows are scored apart; "
    "--fork-stride thins them).",
)
@click.option(
    "--fork-stride",
    type=int,
    default=1,
    show_default=True,
    help="Model steps between the scored windows at each fork (1: every one).",
)
@click.option(
    "--past-steps",
    type=int,
    default=None,
    help="Begin the windows where this many steps of past are whole (default: the longest "
    "past of the models). Give evaluations of different models the same value to --merge them.",
)
@click.option(
    "--merge",
    is_flag=True,
    help="PATHS are evaluation folders of different models on the same windows (each made "
    "with the same settings and --past-steps): write them as one evaluation to -o.",
)
@click.option(
    "--split",
    type=click.Choice(["train", "val", "test"], case_sensitive=False),
    default="test",
    show_default=True,
    help="The split evaluated.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--vae",
    "vaes",
    multiple=True,
    type=click.Path(path_type=Path),
    help="A VAE checkpoint or run folder to look in for the VAE a model was trained with, "
    "where its own run no longer holds it (repeatable; each model takes the one whose "
    "weights it names).",
)
@click.option("--device", default="cpu", show_default=True, help="cpu, cuda, cuda:N.")
@click.option("--no-plots", is_flag=True, help="Tables only.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def main(
    paths: tuple[Path, ...],
    out_dir: Path,
    stride: int,
    samplers: str | None,
    n_samples: int,
    max_windows: int | None,
    fork_stride: int,
    past_steps: int | None,
    merge: bool,
    split: str,
    seed: int,
    vaes: tuple[Path, ...],
    device: str,
    no_plots: bool,
    quiet: bool,
) -> None:
    """Evaluate RUN_DIR|CHECKPOINT... on DATASET (the last path).

    Every model (the diffusion model, its ablations, the baselines) is scored on the same
    windows of the dataset's test recordings: collision-free score, smoothness, best of 1,
    best of N and minFDE, each with a 95% interval over windows, the sampler's speed, and the
    ground truth's own collision-free score.

    With --merge, PATHS are evaluation folders of models scored apart (on a cluster, one job
    a model), merged into one table with every model's curves.
    """
    import sys

    from egonav_model.evaluate import EvalRequest, evaluate, markdown_table, merge_evaluations

    if merge:
        if past_steps is not None or samplers is not None or max_windows is not None:
            raise click.UsageError(
                "--merge takes evaluation folders as they are; --past-steps, --samplers and "
                "--max-windows belong to the evaluations merged"
            )
        if any(p.resolve() == out_dir.resolve() for p in paths):
            raise click.UsageError(
                f"-o {out_dir} is one of the evaluations merged; write the merge elsewhere"
            )
        summary = merge_evaluations(paths, out_dir, plots=not no_plots)
        click.echo(markdown_table(summary))
        click.echo(f"merged {len(paths)} evaluations into {out_dir}")
        return

    if len(paths) < 2:
        raise click.UsageError(
            "give one or more models (run folders or checkpoints), then a DATASET"
        )
    *models, dataset = paths
    req = EvalRequest(
        tuple(str(m) for m in models),
        (str(dataset),),
        str(out_dir),
        stride=stride,
        samplers=tuple(s.strip() for s in samplers.split(",") if s.strip()) if samplers else None,
        n_samples=n_samples,
        max_windows=max_windows,
        fork_stride=fork_stride,
        past_steps=past_steps,
        split=split.lower(),
        seed=seed,
        vaes=tuple(str(v) for v in vaes),
        device=device,
        plots=not no_plots,
        progress=not quiet and sys.stderr.isatty(),
    )
    result = evaluate(req)
    click.echo(result.text())


if __name__ == "__main__":
    main()
