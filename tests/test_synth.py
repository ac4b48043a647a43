"""Synthetic recordings: determinism, splits, a walker that never hits anything and walks like
a person, ground truth that agrees with the geometry, and a depth noise that cleanup fixes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from click.testing import CliRunner
from egonav_cli.synth import main as synth_main

from egonav_data import ingest, load_frames
from egonav_data.stages.depth import clean_depth
from egonav_data.synth import (
    Camera,
    Renderer,
    SynthConfig,
    make_world,
    t_body_camera,
    write_synthetic_recording,
)
from egonav_data.synth.recording import body_rotations
from egonav_data.synth.world import (
    DOOR,
    FLOOR,
    HUMAN,
    OBSTACLE,
    STAIR,
    STAIRS,
    WALL,
    build_mesh,
)

from .rigs import synthetic_depth_views

SMALL = SynthConfig(duration_s=5.0, width=96, height=64, rgbd_hz=15.0, pose_hz=100.0)


def test_same_seed_same_bytes_and_other_seed_other_scene(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    write_synthetic_recording(a, SMALL)
    write_synthetic_recording(b, SMALL)
    write_synthetic_recording(c, SynthConfig(**{**vars(SMALL), "seed": 1}))
    assert a.read_bytes() == b.read_bytes()
    assert Path(f"{a}.json").read_text() == Path(f"{b}.json").read_text()
    assert a.read_bytes() != c.read_bytes()
    truth = json.loads(Path(f"{a}.json").read_text())
    for key in ("scene", "route", "branch_choices", "seed", "split", "tool_version", "config"):
        assert key in truth
    assert truth["config"]["seed"] == 0 and truth["split"] == "train"


def test_splits_draw_scenes_from_disjoint_seeds() -> None:
    seen = {
        split: {SynthConfig(seed=s, split=split).world_seed for s in range(500)}
        for split in ("train", "val", "test")
    }
    assert not seen["train"] & seen["test"]
    assert not seen["train"] & seen["val"]
    assert not seen["val"] & seen["test"]
    w_train, _ = make_world(SynthConfig(duration_s=10, seed=3, split="train"))
    w_test, _ = make_world(SynthConfig(duration_s=10, seed=3, split="test"))
    assert w_train.kind.shape != w_test.kind.shape or not np.array_equal(w_train.kind, w_test.kind)


@pytest.mark.parametrize("seed", range(6))
def test_the_walker_never_passes_through_walls_or_things(seed: int) -> None:
    cfg = SynthConfig(duration_s=40.0, seed=seed, pose_hz=50.0)
    world, walk = make_world(cfg)
    xy = walk.position_m[:, :2]
    # against the grid: every step on walkable floor, a body's half-width from anything solid
    assert np.all(world.clearance_m(xy) >= 0.25)
    # against the mesh the cameras see: no wall, thing or person within 0.25 m of the torso
    build_mesh(world)
    solid = np.isin(world.face_class, (WALL, OBSTACLE, HUMAN, DOOR))
    mesh = o3d.t.geometry.TriangleMesh()
    mesh.vertex.positions = o3d.core.Tensor(world.mesh_vertices)
    faces = world.mesh_faces[solid]
    mesh.triangle.indices = o3d.core.Tensor(faces)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(mesh)
    for height in (0.3, 0.9):  # knees and chest above the floor under the walker
        pts = np.column_stack([xy, world.floor_height(xy) + height]).astype(np.float32)
        dist = scene.compute_distance(o3d.core.Tensor(pts)).numpy()
        assert dist.min() > 0.22, (height, float(dist.min()))


def test_walks_like_a_person() -> None:
    cfg = SynthConfig(duration_s=60.0, seed=2, pose_hz=100.0)
    world, walk = make_world(cfg)
    v = np.linalg.norm(np.diff(walk.position_m[:, :2], axis=0), axis=1) * cfg.pose_hz
    cruising = walk.speed_mps[1:] > 0.9
    assert 1.0 <= np.median(v[cruising]) <= 1.6
    assert v.max() < 1.75
    assert walk.pauses, "a minute's walk has pauses"
    start, length = walk.pauses[0]
    during = (walk.t_s > start + 0.2) & (walk.t_s < start + length - 0.2)
    assert np.all(walk.speed_mps[during] < 0.05)
    # gait bob: on level ground the torso height oscillates at about 2 Hz by a few centimetres
    level = (np.abs(np.gradient(world.floor_height(walk.position_m[:, :2]))) < 1e-9) & (
        walk.speed_mps > 1.0
    )
    z = walk.position_m[level, 2]
    seg = z[:1000] - z[:1000].mean()
    spectrum = np.abs(np.fft.rfft(seg))
    freqs = np.fft.rfftfreq(seg.size, 1.0 / cfg.pose_hz)
    peak = freqs[1:][np.argmax(spectrum[1:])]
    assert 1.5 < peak < 2.4
    assert 0.01 < np.ptp(seg) < 0.08
    # smooth turns: heading changes no faster than a person turns while walking
    yaw_rate = np.abs(np.gradient(np.unwrap(walk.yaw_rad))) * cfg.pose_hz
    assert np.percentile(yaw_rate, 99) < np.radians(90)


def test_stairs_are_climbed_step_by_step() -> None:
    for seed in range(12):
        cfg = SynthConfig(duration_s=50.0, seed=seed, pose_hz=50.0, outdoor_share=0.0)
        world, walk = make_world(cfg)
        on_stairs = world.kind[world.cell_of(walk.position_m[:, :2])] == STAIRS
        if on_stairs.sum() > 50:
            break
    else:
        pytest.fail("no walk over stairs in 12 indoor seeds")
    z = walk.position_m[:, 2]
    floor = world.floor_height(walk.position_m[:, :2])
    assert np.ptp(floor) >= 0.16 * 5  # at least five steps of 16 cm
    # the torso follows the floor, smoothly: no jump of a whole step between two samples
    assert np.max(np.abs(np.diff(z))) < 0.05
    assert np.median(walk.speed_mps[on_stairs]) < 0.8  # slower on stairs


def test_forks_state_probabilities_and_the_walk_takes_the_chosen_branch() -> None:
    found = 0
    for seed in range(8):
        world, walk = make_world(SynthConfig(duration_s=60.0, seed=seed, pose_hz=50.0))
        for f in world.forks:
            assert sum(f.probabilities) == pytest.approx(1.0)
            assert 0 <= f.chosen < len(f.headings_rad)
            d = np.linalg.norm(walk.position_m[:, :2] - np.array(f.position), axis=1)
            if d.min() > 1.0:
                continue  # beyond the part walked
            i = int(np.argmin(d))
            later = np.flatnonzero((np.arange(d.size) > i) & (d > 4.0))
            if later.size == 0:
                continue
            step = walk.position_m[later[0], :2] - np.array(f.position)
            heading = np.arctan2(step[1], step[0])
            diffs = [abs(np.angle(np.exp(1j * (heading - h)))) for h in f.headings_rad]
            assert int(np.argmin(diffs)) == f.chosen
            found += 1
    assert found >= 3


def test_ground_truth_classes_agree_with_the_geometry() -> None:
    cfg = SynthConfig(duration_s=30.0, seed=5, width=212, height=120)
    world, walk = make_world(cfg)
    cam = Camera.d455(cfg.width, cfg.height)
    renderer = Renderer(world, cam)
    rot = body_rotations(walk)
    counts = {FLOOR: 0, WALL: 0, STAIR: 0}
    for i in range(0, walk.t_s.size, walk.t_s.size // 12):
        t_wb = np.eye(4)
        t_wb[:3, :3] = rot[i].as_matrix()
        t_wb[:3, 3] = walk.position_m[i]
        t_wc = t_wb @ t_body_camera()
        view = renderer.render(t_wc)
        v, u = np.nonzero(view.depth_m > 0)
        z = view.depth_m[v, u]
        pts = np.stack([(u - cam.cx) / cam.fx * z, (v - cam.cy) / cam.fy * z, z], 1)
        world_pts = pts @ t_wc[:3, :3].T + t_wc[:3, 3]
        labels = view.labels[v, u]
        floor = labels == FLOOR
        if floor.sum() > 20:
            dz = world_pts[floor, 2] - world.floor_height(world_pts[floor, :2])
            assert np.mean(np.abs(dz) < 0.02) > 0.97  # floor pixels lie on the floor
            counts[FLOOR] += 1
        wall = labels == WALL
        if wall.sum() > 20:
            clear = world.clearance_m(world_pts[wall, :2])
            assert np.mean(clear < 0.08) > 0.95  # wall pixels lie on walls or pillars
            counts[WALL] += 1
        stair = labels == STAIR
        if stair.sum() > 20:
            kinds = world.kind[world.cell_of(world_pts[stair, :2])]
            assert np.mean(kinds == STAIRS) > 0.9
            counts[STAIR] += 1
    assert counts[FLOOR] >= 6 and counts[WALL] >= 3


def test_depth_noise_grows_with_distance_squared_and_cleanup_removes_flying_pixels() -> None:
    cfg = SynthConfig(duration_s=20.0, seed=1, width=424, height=240, outdoor_share=0.0)
    err_near, err_far = [], []
    flying_kept, flying_cleaned, good_kept, good_cleaned = 0, 0, 0, 0
    for clean, noisy in synthetic_depth_views(cfg, 100, 8):
        both = (clean > 0) & (noisy > 0)
        err = noisy - clean
        small = both & (np.abs(err) < 0.5)
        err_near.append(err[small & (clean > 1.8) & (clean < 2.2)])
        err_far.append(err[small & (clean > 5.5) & (clean < 6.5)])
        flying = both & (np.abs(err) > 0.15)
        good = both & (np.abs(err) < 0.05)
        cleaned = clean_depth(noisy) > 0
        flying_kept += int(flying.sum())
        flying_cleaned += int((flying & cleaned).sum())
        good_kept += int(good.sum())
        good_cleaned += int((good & cleaned).sum())
    near, far = np.concatenate(err_near), np.concatenate(err_far)
    assert near.size > 1000 and far.size > 1000
    ratio = np.std(far) / np.std(near)
    assert 5.0 < ratio < 14.0  # (6 / 2)^2 = 9
    # holes on far surfaces
    assert flying_kept > 500
    assert flying_cleaned / flying_kept < 0.2  # cleanup removes most flying pixels ...
    assert good_cleaned / good_kept > 0.5  # ... and keeps most of the good depth


def test_joints_drift_formats_and_preview(tmp_path: Path) -> None:
    cfg = SynthConfig(**{**vars(SMALL), "joints": True, "drift_m_per_sqrt_s": 0.05})
    path = tmp_path / "walk.bag"
    truth = write_synthetic_recording(path, cfg, "ros1-bag", preview=2)
    for suffix in (".top.png", ".frames.png"):
        assert Path(f"{path}{suffix}").stat().st_size > 5000
    report = ingest([path], tmp_path / "ds")
    assert report.ok, report.summary()
    f = load_frames(tmp_path / "ds")
    assert f["joint_positions_rad"].shape == (len(f["t_ns"]), 4)
    assert np.ptp(f["joint_positions_rad"][:, 0]) > 0.2  # hips swing
    # drift: the odometry wanders from the truth, a little
    t_s = (f["t_ns"] - truth["start_ns"]) / 1e9
    rt, rp = np.array(truth["route"]["t_s"]), np.array(truth["route"]["position_m"])
    err = np.linalg.norm(
        f["position_m"][:, :2] - np.stack([np.interp(t_s, rt, rp[:, k]) for k in range(2)], 1),
        axis=1,
    )
    assert 0.005 < err[-1] < 0.5


def test_synth_cli(tmp_path: Path) -> None:
    out = tmp_path / "cli.mcap"
    r = CliRunner().invoke(
        synth_main,
        [
            "-o",
            str(out),
            "--duration",
            "2",
            "--resolution",
            "64x48",
            "--split",
            "val",
            "--seed",
            "7",
        ],
    )
    assert r.exit_code == 0, r.output
    truth = json.loads(Path(f"{out}.json").read_text())
    assert truth["split"] == "val" and truth["world_seed"] == 3 * 7 + 1
    flag = CliRunner().invoke(
        synth_main,
        ["-o", str(tmp_path / "p.mcap"), "--duration", "1", "--resolution", "64x48", "--preview"],
    )
    assert flag.exit_code == 0, flag.output
    assert Path(f"{tmp_path / 'p.mcap'}.frames.png").stat().st_size > 5000
    bad = CliRunner().invoke(synth_main, ["-o", str(out), "--resolution", "big"])
    assert bad.exit_code == 2 and "WIDTHxHEIGHT" in bad.output
    bad = CliRunner().invoke(synth_main, ["-o", str(out), "--rgbd-hz", "100"])
    assert bad.exit_code == 2 and "rgbd_hz" in bad.output


def test_people_walk_about_and_never_meet_the_wearer() -> None:
    found = 0
    for seed in range(10):
        cfg = SynthConfig(duration_s=40.0, seed=seed, pose_hz=50.0, width=160, height=90)
        world, walk = make_world(cfg)
        if not world.movers:
            continue
        found += 1
        for m in world.movers:
            pos = np.array([m.position(float(t))[0] for t in walk.t_s])
            gap = np.linalg.norm(pos - walk.position_m[:, :2], axis=1)
            assert gap.min() > 0.5  # centre to centre: two half-widths and room to pass
        # the people are seen: some frame shows human pixels that are not standing things
        renderer = Renderer(world, Camera.d455(cfg.width, cfg.height))
        rot = body_rotations(walk)
        seen = 0
        for i in range(0, walk.t_s.size, 25):
            t_wb = np.eye(4)
            t_wb[:3, :3] = rot[i].as_matrix()
            t_wb[:3, 3] = walk.position_m[i]
            moving = renderer.render(t_wb @ t_body_camera(), float(walk.t_s[i])).labels
            still = renderer.render(t_wb @ t_body_camera()).labels
            seen += int(((moving == HUMAN) & (still != HUMAN)).sum())
        assert seen > 0
        if found >= 2:
            break
    assert found >= 2


def test_ros2_bag_same_bytes_and_format_from_the_name(tmp_path: Path) -> None:
    a, b = tmp_path / "a" / "walk", tmp_path / "b" / "walk"
    for p in (a, b):
        write_synthetic_recording(p, SMALL, "ros2-bag")
    names = sorted(f.name for f in a.iterdir())
    assert names == ["metadata.yaml", "walk.db3"]  # the bag's files under their final names
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert not [p for p in tmp_path.rglob(".tmp-*")]
    runner = CliRunner()
    r = runner.invoke(
        synth_main, ["-o", str(tmp_path / "x.bag"), "--duration", "1", "--resolution", "32x24"]
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "x.bag").read_bytes().startswith(b"#ROSBAG V2.0")
    r = runner.invoke(synth_main, ["-o", str(tmp_path / "y.mcap"), "--format", "ros1-bag"])
    assert r.exit_code == 2 and "does not fit" in r.output
