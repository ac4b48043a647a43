"""egonav-bench ethucy: trajectory-only prediction on ETH/UCY, against the published table.

    egonav-bench ethucy -o OUT [--data ROOT] [--scenes eth,hotel,...] [--size quick|full]
                        [--workers N (2)]

Leave one scene out on the Social-GAN splits (ROOT/SCENE/{train,val,test}), at the
annotations' own 2.5 Hz, best of 20; OUT/ethucy.md and OUT/ethucy.json (see
egonav_model.ethucy and docs/ethucy.md). Started again, it redoes nothing finished.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .common import handle_errors

DEFAULT_DATA = Path("..") / "shared" / "data" / "real" / "ethucy"
"""The split folders beside a checkout of this repository (run from its root)."""


def _names(value: str, option: str, known: tuple[str, ...]) -> tuple[str, ...]:
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    unknown = [v for v in names if v not in known]
    if unknown or not names:
        raise click.BadParameter(
            f"unknown {option[2:]} {', '.join(unknown) or '(none)'}; choose from "
            f"{', '.join(known)}",
            param_hint=option,
        )
    return names


@click.command("ethucy", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("-o", "--output", "out", required=True, type=click.Path(path_type=Path))
@click.option(
    "--data",
    type=click.Path(path_type=Path),
    default=DEFAULT_DATA,
    show_default=True,
    help="Folder of the Social-GAN splits: SCENE/train, SCENE/val, SCENE/test.",
)
@click.option("--scenes", default="eth,hotel,univ,zara1,zara2", show_default=True,
              help="Comma-separated scenes to run (the mean is over these).")  # fmt: skip
@click.option("--models", default="cv,cv_sampled,lstm,diffusion", show_default=True,
              help="Comma-separated models.")  # fmt: skip
@click.option("--size", type=click.Choice(["quick", "full"]), default="full", show_default=True,
              help="quick: a few training steps and test windows (for tests).")  # fmt: skip
@click.option("--workers", type=int, default=2, show_default=True,
              help="Scenes run at once, each in its own process with cores / N torch threads "
                   "(the models are small: one thread a process uses the cores best).")  # fmt: skip
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
@handle_errors
def ethucy(
    out: Path, data: Path, scenes: str, models: str, size: str, workers: int, seed: int,
    quiet: bool,
) -> None:  # fmt: skip
    """ETH/UCY leave-one-scene-out: ingest at 2.5 Hz -> cv, cv_sampled, lstm, diffusion ->
    best-of-20 ADE / FDE per scene and their mean -> OUT/ethucy.md, OUT/ethucy.json."""
    from egonav_model.ethucy import MODELS, SCENES, EthUcyRequest, run_ethucy

    chosen = _names(scenes, "--scenes", SCENES)
    picked = _names(models, "--models", MODELS)
    if not data.is_dir():
        raise click.BadParameter(
            f"{data} is not a folder; pass --data with the folder of the Social-GAN splits "
            "(eth/, hotel/, univ/, zara1/, zara2/)",
            param_hint="--data",
        )
    command = f"egonav-bench ethucy -o {out} --size {size} --workers {workers}"
    if chosen != SCENES:
        command += f" --scenes {','.join(chosen)}"
    if picked != MODELS:
        command += f" --models {','.join(picked)}"
    if data != DEFAULT_DATA:
        command += f" --data {data}"
    req = EthUcyRequest(
        str(data), str(out), chosen, picked, size, workers, seed,
        progress=not quiet and sys.stderr.isatty(), command=command,
    )  # fmt: skip
    run_ethucy(req)
    click.echo(f"results: {out / 'ethucy.md'}, {out / 'ethucy.json'}")
