"""ETH/UCY at its own 2.5 Hz: ingest keeps the annotations and a causal heading, windows of
8 + 12 steps, the constant-velocity baselines reproduce the field's figures, and the bench runs
end to end (egonav_model.ethucy, cli/bench_ethucy.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from egonav_cli.bench_ethucy import ethucy as ethucy_command
from scipy.spatial.transform import Rotation

from egonav_data import Dataset, ingest, load_frames
from egonav_data.recording.folders import heading_from_past
from egonav_model import metrics as M
from egonav_model.config import named_config
from egonav_model.ethucy import (
    INGEST,
    KNOWN_CV,
    SCENES,
    EthUcyRequest,
    best_of_n,
    constant_velocity,
    markdown_report,
    run_ethucy,
    scene_windows,
    score_samples,
)
from egonav_model.predictor import Predictor, StreamingPredictor
from egonav_model.windows import WindowSpec

from .conftest import real

STEP_NS = 400_000_000


def _walks(
    seed: int, peds: int, samples: int, first_ped: int = 1
) -> list[tuple[int, int, float, float]]:
    """Rows `frame ped x y` of pedestrians walking with a slow random turn, 2 decimals (as the
    Social-GAN files), each one's frames starting at its own multiple of 10."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(first_ped, first_ped + peds):
        start = 10 * int(rng.integers(0, 20))
        heading, speed = rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.6)
        xy = rng.uniform(-5, 5, 2)
        for k in range(samples):
            heading += rng.normal(0, 0.08)
            xy = xy + 0.4 * speed * np.array([np.cos(heading), np.sin(heading)])
            rows.append((start + 10 * k, p, round(float(xy[0]), 2), round(float(xy[1]), 2)))
    return rows


def _write(path: Path, rows: list[tuple[int, int, float, float]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{f}\t{p}.0\t{x}\t{y}\n" for f, p, x, y in sorted(rows)))
    return path


def _scene_root(root: Path, scene: str = "hotel") -> Path:
    """A tiny Social-GAN split folder for one scene: two training files, one val, one test."""
    _write(root / scene / "train" / "a_train.txt", _walks(1, 6, 30))
    _write(root / scene / "train" / "b_train.txt", _walks(2, 6, 30))
    _write(root / scene / "val" / "a_val.txt", _walks(3, 3, 25))
    _write(root / scene / "test" / "c.txt", _walks(4, 4, 26))
    return root


# --------------------------------------------------------------------------- ingest
def test_ingest_keeps_the_annotations_at_2_5_hz(tmp_path: Path) -> None:
    src = real("ethucy", "zara1", "test", "crowds_zara01.txt")
    rec = ingest([src], tmp_path / "ds", INGEST).recordings[0]
    assert rec.status == "done", rec.reason
    assert Dataset.open(tmp_path / "ds").info["fps"] == 2.5
    f = load_frames(tmp_path / "ds")
    raw = np.loadtxt(src)
    assert len(f["t_ns"]) == len(raw)  # one frame an annotation, none made between
    topics = Dataset.open(tmp_path / "ds").marker(rec.recording_id)["track_topics"]
    for tid, topic in enumerate(topics):
        mine = raw[raw[:, 1] == float(topic.split("/")[-1])]
        mine = mine[np.argsort(mine[:, 0])]
        sel = f["track_id"] == tid
        assert np.array_equal(f["t_ns"][sel], mine[:, 0].astype(np.int64) * 40_000_000)
        assert np.array_equal(f["position_m"][sel][:, :2], mine[:, 2:4])  # bit for bit
        assert np.all(f["position_m"][sel][:, 2] == 0.0)


def test_heading_and_velocity_use_no_future_position(tmp_path: Path) -> None:
    rows = _walks(7, 1, 30)
    rows[3] = (rows[3][0], rows[3][1], rows[2][2], rows[2][3])  # stands still at step 3
    frames = []
    for k, changed in enumerate((None, 17)):
        mine = list(rows)
        if changed is not None:  # move one future position far away
            f, p, x, y = mine[changed]
            mine[changed] = (f, p, x + 3.0, y - 2.0)
        src = _write(tmp_path / f"walk{k}.txt", mine)
        rep = ingest([src], tmp_path / f"ds{k}", INGEST).recordings[0]
        assert rep.status == "done", rep.reason
        frames.append(load_frames(tmp_path / f"ds{k}"))
    a, b = frames
    for key in ("orientation_xyzw", "velocity_mps", "angular_velocity_radps"):
        assert np.array_equal(a[key][:17], b[key][:17]), key
        assert not np.allclose(a[key][17], b[key][17]), key
    # the heading is the direction of the last displacement; held while standing; the first
    # sample has no past: yaw 0 (the world's +X), and its velocity is 0
    xy = a["position_m"][:, :2]
    yaw = Rotation.from_quat(a["orientation_xyzw"]).as_euler("xyz")[:, 2]
    d = np.diff(xy, axis=0)
    want = np.arctan2(d[:, 1], d[:, 0])
    want[2] = want[1]  # step 3 did not move
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw[1:] - want))), 0.0, atol=1e-12)
    assert yaw[0] == 0.0
    np.testing.assert_allclose(a["velocity_mps"][1:, :2], d / 0.4)
    assert np.all(a["velocity_mps"][0] == 0.0)


def test_heading_from_past_by_itself() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(40, dtype=np.int64) * STEP_NS
    xy = np.cumsum(rng.normal(0, 0.4, (40, 2)), axis=0)
    base = heading_from_past(t, xy)
    for j in (1, 5, 39):
        moved = xy.copy()
        moved[j] += 1.0
        np.testing.assert_array_equal(heading_from_past(t, moved)[:j], base[:j])
    assert heading_from_past(t, np.zeros((40, 2))).tolist() == [0.0] * 40  # never moves


def test_rows_off_the_grid_are_refused_at_2_5_hz(tmp_path: Path) -> None:
    rows = _walks(5, 2, 10)
    rows.append((rows[-1][0] + 5, rows[-1][1], 0.0, 0.0))  # half a step after the last
    src = _write(tmp_path / "odd.txt", rows)
    rep = ingest([src], tmp_path / "ds", INGEST).recordings[0]
    assert rep.status == "failed"
    assert "lie between the grid's times" in rep.reason
    assert ingest([src], tmp_path / "ds20").recordings[0].status == "done"  # 20 Hz: as before


# --------------------------------------------------------------------------- windows
def test_windows_of_8_and_12_steps_at_2_5_hz(tmp_path: Path) -> None:
    rows = _walks(9, 2, 26)
    rows += [(f, 3, x, y) for f, _, x, y in _walks(10, 1, 19)]  # too short for one window
    src = _write(tmp_path / "w.txt", rows)
    ingest([src], tmp_path / "ds", INGEST, split="test")
    cfg = named_config("ethucy")
    assert (cfg.past_steps, cfg.future_steps, cfg.rate_hz, cfg.variant) == (8, 12, 2.5, "traj_only")
    assert WindowSpec.from_config(cfg).frame_step(2.5) == 1
    w = scene_windows(tmp_path / "ds", cfg, "test")
    assert len(w) == 2 * (26 - 19)
    b = w.batch(np.arange(len(w)))
    assert b["past"].shape == (14, 8, 9) and b["future"].shape == (14, 12, 9)
    # in the ego frame of the last past step: origin there, +X the last displacement
    f = load_frames(tmp_path / "ds")
    t = int(b["frame_index"][0])
    xy = f["position_m"][t - 7 : t + 13, :2]
    v = xy[7] - xy[6]
    c, s = v / np.linalg.norm(v)
    ego = (xy - xy[7]) @ np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(b["past"][0, :, :2], ego[:8], atol=1e-5)
    np.testing.assert_allclose(b["future"][0, :, :2], ego[8:], atol=1e-5)
    assert b["past"][0, -1, 1] == 0.0 and abs(b["past"][0, -2, 1]) < 1e-6


# --------------------------------------------------------------------------- metrics, baselines
def test_best_of_n_is_the_metrics_window_by_window() -> None:
    rng = np.random.default_rng(1)
    samples, truth = rng.normal(size=(6, 20, 12, 2)), rng.normal(size=(6, 12, 2))
    ade, fde, joint = best_of_n(samples, truth)
    for i in range(6):
        pad = np.concatenate([samples[i], np.zeros((20, 12, 1))], -1)  # metrics take xyz
        tr = np.concatenate([truth[i], np.zeros((12, 1))], -1)
        assert ade[i] == pytest.approx(M.min_ade(pad, tr))
        assert fde[i] == pytest.approx(M.min_fde(pad, tr))
        assert joint[i] == pytest.approx(M.fde_of_best_ade(pad, tr))
    assert np.all(fde <= joint)


def test_constant_velocity_baselines_reproduce_the_known_figures(tmp_path: Path) -> None:
    """The field's constant velocity (0.53 / 1.15) and sampled constant velocity (0.42 / 0.87),
    mean over the five scenes, ADE / FDE independent minima. Tolerance 0.01 m: the published
    figures are rounded to 0.01 (up to 0.005 off), and the sampled model's means move by at
    most 0.002 (ADE) and 0.004 (FDE) between seeds (8 seeds tried)."""
    cfg = named_config("ethucy")
    plain, sampled = [], []
    for i, scene in enumerate(SCENES):
        files = sorted(real("ethucy", scene, "test").glob("*.txt"))
        assert ingest(files, tmp_path / scene, INGEST, split="test").ok
        w = scene_windows(tmp_path / scene, cfg, "test")
        b = w.batch(np.arange(len(w)))
        truth = b["future"][..., :2]
        plain.append(score_samples(constant_velocity(b["past"], 12), truth))
        rng = np.random.default_rng([0, i])
        sampled.append(score_samples(constant_velocity(b["past"], 12, 20, 25.0, rng), truth))
    assert [s.n for s in plain] == [364, 1197, 24334, 2356, 5910]
    for name, scores in (("cv", plain), ("cv_sampled", sampled)):
        ade, fde = np.mean([s.ade for s in scores]), np.mean([s.fde for s in scores])
        assert (ade, fde) == pytest.approx(KNOWN_CV[name], abs=0.01), name


# --------------------------------------------------------------------------- the bench
def test_the_bench_runs_end_to_end_and_resumes(tmp_path: Path) -> None:
    root = _scene_root(tmp_path / "data")
    out = tmp_path / "out"
    # workers=2: one torch thread (these models are small; threads only contend)
    req = EthUcyRequest(str(root), str(out), scenes=("hotel",), size="quick", workers=2)
    table = run_ethucy(req)
    assert json.loads((out / "ethucy.json").read_text()) == table
    assert set(table) == {"scenes", "mean"}
    hotel = table["scenes"]["hotel"]
    assert list(hotel) == ["cv", "cv_sampled", "lstm", "diffusion"]
    for score in hotel.values():
        assert set(score) == {"ade", "fde", "fde_joint", "n"}
        assert score["n"] == 4 * (26 - 19)
        assert 0 < score["ade"] < 10 and score["fde"] <= score["fde_joint"] + 1e-12
    assert hotel["cv"]["fde"] == hotel["cv"]["fde_joint"]  # one future: both FDEs agree
    assert table["mean"] == hotel
    # the cv run through the predictor is the protocol's constant velocity
    test = scene_windows(out / "data" / "hotel", named_config("ethucy"), "test")
    b = test.batch(np.arange(len(test)))
    want = score_samples(constant_velocity(b["past"], 12), b["future"][..., :2])
    assert hotel["cv"]["ade"] == pytest.approx(want.ade, abs=1e-5)
    md = (out / "ethucy.md").read_text()
    assert "| diffusion |" in md and "Caveats" in md
    # one scene: its mean is no benchmark figure, and the five-scene published rows stay out
    assert "## Mean over hotel alone" in md and "Only 1 of the 5 scenes ran" in md
    assert "Social-GAN 20V-20" not in md and "above Social-GAN" not in md
    every = {"scenes": {s: hotel for s in SCENES}, "mean": hotel}
    full = markdown_report(every, req, {"seconds": 60.0, "cores": 2, "load_average": [1.0]})
    assert "## Mean over the scenes\n" in full and "Only" not in full
    assert "| Social-GAN 20V-20 (no pooling) | trajectory | 0.58 | 1.18 |" in full
    assert "stands (mean, ADE / FDE)" in full and "Social-GAN 20V-20 (no pooling) (0.58" in full
    # started again it redoes nothing: no score is computed again, the table is the same
    scores = sorted((out / "scores" / "hotel").glob("*.json"))
    stamps = [p.stat().st_mtime_ns for p in scores]
    assert run_ethucy(req) == table
    assert [p.stat().st_mtime_ns for p in scores] == stamps


def test_the_command(tmp_path: Path) -> None:
    root = _scene_root(tmp_path / "data", "zara1")
    out = tmp_path / "out"
    args = ["-o", str(out), "--data", str(root), "--scenes", "zara1", "--size", "quick",
            "--models", "cv,cv_sampled", "--workers", "2", "-q"]  # fmt: skip
    r = CliRunner().invoke(ethucy_command, args)
    assert r.exit_code == 0, r.output
    assert set(json.loads((out / "ethucy.json").read_text())["mean"]) == {"cv", "cv_sampled"}
    assert "--scenes zara1" in (out / "ethucy.md").read_text()
    bad = CliRunner().invoke(ethucy_command, ["-o", str(out), "--scenes", "paris"])
    assert bad.exit_code == 2 and "unknown scenes paris" in bad.output
    missing = CliRunner().invoke(ethucy_command, ["-o", str(out), "--data", str(tmp_path / "x")])
    assert missing.exit_code == 2 and "Social-GAN splits" in missing.output


def test_streaming_predictor_takes_poses_at_2_5_hz(tmp_path: Path) -> None:
    """A 2.5 Hz model's poses come every 0.4 s: no gap for the streaming predictor."""
    root = _scene_root(tmp_path / "data")
    out = tmp_path / "out"
    req = EthUcyRequest(str(root), str(out), scenes=("hotel",), models=("cv",), size="quick")
    run_ethucy(req)
    p = Predictor.from_checkpoint(out / "runs" / "hotel" / "cv")
    s = StreamingPredictor(p)
    f = load_frames(out / "data" / "hotel")
    sel = np.flatnonzero(f["track_id"] == 0)[:8]
    for i in sel:
        s.add_pose(int(f["t_ns"][i]), f["position_m"][i], f["orientation_xyzw"][i])
    assert s.ready()
    got = s.predict(n_samples=1).position_m[0]
    xy = f["position_m"][sel, :2]
    want = xy[-1] + np.arange(1, 13)[:, None] * (xy[-1] - xy[-2])
    np.testing.assert_allclose(got[:, :2], want, atol=1e-5)
