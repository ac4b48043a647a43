"""egonav-train: the VAE, its latents, then the trajectory model, into one run folder."""

from __future__ import annotations

from pathlib import Path

import click

from .common import handle_errors


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("datasets", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "-o",
    "--output",
    "run_dir",
    required=True,
    type=click.Path(path_type=Path),
    help="The run folder (resumed where it holds this run).",
)
@click.option(
    "--config",
    "config",
    default="cpu",
    show_default=True,
    help="A named config (tiny, cpu, paper, ethucy) or a TOML file overriding one.",
)
@click.option(
    "--model",
    "model",
    default=None,
    help="diffusion (default), an ablation (no_attention, rgbd_only, no_vm_prediction, "
    "markov_past, traj_only) or a baseline (cv: constant velocity, no training; lstm: the "
    "LSTM-VAE; cxa: the cascaded cross-attention transformer).",
)
@click.option(
    "--max-steps",
    type=int,
    default=None,
    help="Steps of the trajectory model (default: the config's train.max_steps).",
)
@click.option(
    "--vae-steps",
    type=int,
    default=None,
    help="Steps of the VAE (default: the config's vae.max_steps).",
)
@click.option(
    "--vae",
    default=None,
    help="Use this VAE (a run folder or a checkpoint file) instead of training one.",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--device",
    default="auto",
    show_default=True,
    help="auto (CUDA where present), cpu, cuda, cuda:N.",
)
@click.option(
    "--panorama-cache-mb",
    type=click.IntRange(min=0),
    default=4096,
    show_default=True,
    help="Decode the VAE's training panoramas once into memory when they fit in this many "
    "MiB (0.31 MiB each); 0: decode every batch from the dataset.",
)
@click.option(
    "--latent-cache",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Keep the VM latents here instead of RUN_DIR/latents, to share them between runs "
    "of one VAE (kept per VAE and recording, never stale).",
)
@click.option("--force", is_flag=True, help="Start over where the folder holds another run.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def main(
    datasets: tuple[Path, ...],
    run_dir: Path,
    config: str,
    model: str | None,
    max_steps: int | None,
    vae_steps: int | None,
    vae: str | None,
    seed: int,
    device: str,
    panorama_cache_mb: int,
    latent_cache: Path | None,
    force: bool,
    quiet: bool,
) -> None:
    """Train on DATASET... (folders made by egonav-ingest and egonav-build-vm).

    The recordings' splits come from their markers (egonav-ingest --split, synthetic
    sidecars) or a seeded hash of their ids. A run folder that holds the same run resumes
    where it stopped; one with another config is refused with the difference named.
    """
    import sys

    from egonav_model.config import load_config
    from egonav_model.train import TrainRequest, train

    cfg = load_config(config, variant=model)
    req = TrainRequest(
        tuple(str(d) for d in datasets),
        str(run_dir),
        cfg,
        max_steps=max_steps,
        vae_steps=vae_steps,
        seed=seed,
        device=device,
        vae=vae,
        force=force,
        panorama_cache_mb=panorama_cache_mb,
        latent_cache=str(latent_cache) if latent_cache else None,
        progress=not quiet and sys.stderr.isatty(),
    )
    summary = train(req)
    if summary.rank == 0:
        click.echo(summary.text())


if __name__ == "__main__":
    main()
