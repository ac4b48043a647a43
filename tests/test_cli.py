"""The command-line wiring: flags reach the library, exit codes follow SPEC §7."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner
from egonav_cli.demo import main as demo_main
from egonav_cli.ingest import main as ingest_main

from egonav_data import Dataset, load_frames

from .conftest import real


def test_ingest_cli_success_report_and_skip(tiny_mcap: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    report = tmp_path / "report.json"
    r = CliRunner().invoke(ingest_main, [str(tiny_mcap), "-o", str(out), "--report", str(report)])
    assert r.exit_code == 0, r.output
    assert "1 done" in r.output
    data = json.loads(report.read_text())
    assert data["totals"]["done"] == 1 and data["recordings"][0]["frames"] > 50
    again = CliRunner().invoke(
        ingest_main, [str(tiny_mcap), "-o", str(out), "--report", str(report)]
    )
    assert again.exit_code == 0 and "1 skipped" in again.output
    skipped = json.loads(report.read_text())["recordings"][0]
    assert skipped["status"] == "skipped"
    assert skipped["frames"] == data["recordings"][0]["frames"]
    assert skipped["dropped"] == data["recordings"][0]["dropped"]


def test_ingest_cli_flags_reach_the_config(tmp_path: Path) -> None:
    src = real("sevenscenes_redkitchen")
    out = tmp_path / "ds"
    cfg = tmp_path / "c.toml"
    cfg.write_text("[ingest]\nkeyframe_distance_m = 0.5\n")
    r = CliRunner().invoke(
        ingest_main,
        [
            str(src),
            "-o",
            str(out),
            "--world-up",
            "-y",
            "--config",
            str(cfg),
            "--topic",
            "pose=/pose",
        ],
    )
    assert r.exit_code == 0, r.output
    marker = Dataset.open(out).markers()["sevenscenes_redkitchen"]
    assert marker["config"]["world_up"] == "-y"
    assert marker["config"]["keyframe_distance_m"] == 0.5
    assert marker["config"]["topics"] == {"pose": "/pose"}
    assert len(load_frames(out)["t_ns"]) == 664


def test_ingest_cli_usage_errors_exit_2(tiny_mcap: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    r = runner.invoke(ingest_main, [str(tiny_mcap), "-o", str(tmp_path / "a"), "--topic", "pose"])
    assert r.exit_code == 2 and "ROLE=TOPIC" in r.output
    r = runner.invoke(ingest_main, [str(tiny_mcap), "-o", str(tmp_path / "a"), "--topic", "x=/y"])
    assert r.exit_code == 2 and "unknown role" in r.output
    r = runner.invoke(ingest_main, [str(tiny_mcap), "-o", str(tmp_path / "a"), "--shard", "3/2"])
    assert r.exit_code == 2 and "--shard must be I/N" in r.output
    r = runner.invoke(ingest_main, [str(tiny_mcap)])
    assert r.exit_code == 2
    r = runner.invoke(ingest_main, ["--help"])
    assert r.exit_code == 0 and "--workers" in r.output


def test_ingest_cli_missing_source_exits_2_in_one_line(tmp_path: Path) -> None:
    r = CliRunner().invoke(ingest_main, [str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "d")])
    assert r.exit_code == 2
    assert "does not exist" in r.output and "Traceback" not in r.output
    assert not (tmp_path / "d").exists()


def test_demo_runs_end_to_end(tmp_path: Path) -> None:
    """The README's main command, at a test's size: recordings to a metrics table."""
    args = ["-o", str(tmp_path), "--duration", "12", "--resolution", "64x48", "--vae-steps",
            "2", "--steps", "2", "-q"]  # fmt: skip
    r = CliRunner().invoke(demo_main, args)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "trajectory.png").stat().st_size > 1000
    assert (tmp_path / "dataset" / "vm").is_dir()
    f = load_frames(tmp_path / "dataset")
    assert len(f["t_ns"]) >= 2 * 12 * 20 - 10  # two 12 s walks at 20 Hz
    assert "| diffusion |" in r.output and "| cv |" in r.output and "| ground_truth |" in r.output
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["windows"] >= 1 and set(metrics["models"]) == {"diffusion", "cv", "ground_truth"}
    assert (tmp_path / "eval" / "samples.png").stat().st_size > 10_000
    assert (tmp_path / "results.md").exists()

    # started again it redoes nothing, and the stage times stay those of the run that did it
    first = json.loads((tmp_path / "bench.json").read_text())["stages"]
    assert {"synth", "ingest", "build_vm", "train diffusion", "train cv", "eval"} <= set(first)
    again = CliRunner().invoke(demo_main, args)
    assert again.exit_code == 0, again.output
    assert "kept (same models and settings)" in again.output
    assert json.loads((tmp_path / "bench.json").read_text())["stages"] == first
    assert "| total |" in (tmp_path / "results.md").read_text()
