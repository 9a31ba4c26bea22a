"""Synthetic scenes: deterministic by seed, readable by both loaders, grasps on their objects."""
from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from grasp.imageio import read_depth, read_rgb
from training.data.cornell import CornellDataset
from training.data.jacquard import JacquardDataset
from training.synthetic import SceneConfig, generate_dataset, generate_scene, scene_seed
from training.synthetic.__main__ import main
from training.synthetic.writer import cornell_paths
from tests.support.paths import REPO_ROOT


@pytest.fixture(scope="module")
def cornell_scenes():
    config = SceneConfig(style="cornell")
    return [generate_scene(config, scene_seed(7, i)) for i in range(6)]


def _files_digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_scene_other_seed_other_scene():
    config = SceneConfig()
    a, b = generate_scene(config, scene_seed(3, 0)), generate_scene(config, scene_seed(3, 0))
    c = generate_scene(config, scene_seed(3, 1))
    for name in ("rgb", "depth", "depth_perfect", "labels"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.grasps == b.grasps
    assert not np.array_equal(a.rgb, c.rgb)


def test_files_are_byte_identical_whatever_the_worker_count(tmp_path):
    generate_dataset(tmp_path / "one", 3, seed=5, workers=1)
    generate_dataset(tmp_path / "two", 3, seed=5, workers=2)
    one, two = _files_digest(tmp_path / "one"), _files_digest(tmp_path / "two")
    assert len(one) == 3 * 4 + 1  # rgb, depth, cpos, cneg per scene + z.txt
    assert one == two


def test_cornell_files_read_back_with_the_cornell_loader(tmp_path, cornell_scenes):
    generate_dataset(tmp_path, 6, seed=7, fmt="cornell")
    data = CornellDataset(tmp_path)
    assert len(data) == 6
    assert data.names == [f"pcd{100 + i:04d}" for i in range(6)]
    assert len(set(data.object_ids)) == 6
    for i, scene in enumerate(cornell_scenes):
        sample = data[i]
        assert sample.rgb.shape == (480, 640, 3) and sample.depth.dtype == np.float32
        np.testing.assert_array_equal(sample.rgb, scene.rgb)
        np.testing.assert_allclose(sample.depth, np.nan_to_num(scene.depth, nan=0.0), atol=1e-7)
        assert len(sample.grasps) == len(scene.grasps) > 0
        for read, made in zip(sample.grasps, scene.grasps):
            assert read.x == pytest.approx(made.x, abs=0.01) and read.y == pytest.approx(made.y, abs=0.01)
            assert read.length == pytest.approx(made.length, abs=0.02)
            assert np.cos(2 * (read.angle - made.angle)) > 0.9999


def test_jacquard_files_read_back_with_the_jacquard_loader(tmp_path):
    generate_dataset(tmp_path, 2, seed=11, fmt="jacquard")
    config = SceneConfig(style="jacquard")
    for kind in ("perfect", "stereo"):
        data = JacquardDataset(tmp_path, depth=kind)
        assert len(data) == 2
        for i in range(2):
            scene = generate_scene(config, scene_seed(11, i))
            sample = data[i]
            assert sample.rgb.shape == (1024, 1024, 3)
            assert len(sample.grasps) == len(scene.grasps) > 0
            for read, made in zip(sample.grasps, scene.grasps):
                assert read.x == pytest.approx(made.x, abs=1e-4) and read.length == pytest.approx(made.length, abs=1e-2)
                assert np.cos(2 * (read.angle - made.angle)) > 0.9999
            if kind == "stereo":
                # Holes are written as -1.0, like the real stereo files.
                stereo = read_depth(next((tmp_path).rglob(f"0_*x{i:06d}_stereo_depth.tiff")))
                assert set(np.unique(stereo[stereo <= 0])) <= {-1.0}
                np.testing.assert_array_equal(stereo < 0, ~np.isfinite(scene.depth))


def test_every_rectangle_lies_on_its_object(cornell_scenes):
    for scene in cornell_scenes:
        assert scene.grasps
        for g, label in zip(scene.grasps, scene.grasp_labels):
            u, v = int(round(g.x)), int(round(g.y))
            assert scene.labels[v, u] == label
            assert scene.depth_perfect[v, u] < scene.table_depth[v, u] - 0.002


def test_sensor_depth_at_rectangle_centres_is_above_the_table(tmp_path, cornell_scenes):
    """What a loader reads (noisy depth with holes) still shows the object at the grasp centres."""
    generate_dataset(tmp_path, 6, seed=7, fmt="cornell")
    above = total = 0
    for i, scene in enumerate(cornell_scenes):
        depth = read_depth(cornell_paths(tmp_path, i)["depth"])
        for g in scene.grasps:
            u, v = int(round(g.x)), int(round(g.y))
            patch = depth[v - 1:v + 2, u - 1:u + 2]
            valid = patch[patch > 0]
            if valid.size == 0:
                continue  # a sensor hole: allowed, the input inpaints it
            total += 1
            above += float(np.median(valid)) < scene.table_depth[v, u] - 0.001
    assert total > 10 and above / total >= 0.9


def test_grasp_sizes_are_like_cornells(cornell_scenes):
    grasps = [g for s in cornell_scenes for g in s.grasps]
    assert all(18 <= g.width <= 32 for g in grasps)        # Cornell's jaws: 21-37 px measured
    assert all(5 <= g.length <= 150 for g in grasps)       # within the gripper's 150 px
    # Dense labels (10-24 tries per object, as many as fit apart): measured 103 on 10 objects here;
    # the first, sparse generator gave about 4 per object.
    labelled_objects = sum(len(set(s.grasp_labels)) for s in cornell_scenes)
    assert len(grasps) >= 8 * labelled_objects


def test_object_variety():
    config = SceneConfig(objects_min=2, objects_max=5)
    kinds = set()
    for i in range(8):
        scene = generate_scene(config, scene_seed(1, i))
        assert 1 <= len(scene.kinds) <= 5
        assert set(np.unique(scene.labels)) - {0} <= set(range(1, len(scene.kinds) + 1))
        kinds.update(scene.kinds)
    assert len(kinds) >= 6


def test_synthetic_depth_matches_real_cornell_files(tmp_path, sample_data):
    """Same file kinds as the real Cornell samples; depths in the same range of metres."""
    generate_dataset(tmp_path, 2, seed=2, fmt="cornell")
    real_rgb = read_rgb(sample_data / "cornell/01/pcd0100r.png")
    real = read_depth(sample_data / "cornell/01/pcd0100d.tiff")
    ours = read_depth(cornell_paths(tmp_path, 0)["depth"])
    assert read_rgb(cornell_paths(tmp_path, 0)["rgb"]).shape == real_rgb.shape
    assert ours.shape == real.shape and ours.dtype == real.dtype
    assert 0.4 < np.median(ours[ours > 0]) < 2.0 and 0.4 < np.median(real) < 2.0


@pytest.mark.parametrize("argv, message", [
    (["--n", "0"], "at least 1"),
    (["--n", "2", "--objects-min", "3", "--objects-max", "2"], "--objects-min"),
    (["--n", "2", "--format", "coco"], "invalid choice"),
    (["--n", "2", "--seed", "x"], "whole number"),
    (["--n", "2", "--objects-max", "40"], "at most 12"),
])
def test_cli_rejects_bad_arguments(tmp_path, capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["--out", str(tmp_path / "out"), *argv])
    assert exit_info.value.code != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_cli_writes_scenes_contact_sheet_and_progress(tmp_path):
    sheet = tmp_path / "sheet.png"
    run = subprocess.run([sys.executable, "-m", "training.synthetic", "--out", str(tmp_path / "data"), "--n", "2",
                          "--seed", "4", "--workers", "1", "--contact-sheet", str(sheet)],
                         cwd=REPO_ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert "2/2" in run.stderr  # tqdm's progress bar
    assert len(CornellDataset(tmp_path / "data")) == 2
    image = read_rgb(sheet)
    assert image.shape[0] > 200 and image.shape[1] > 3 * 300


def test_the_services_training_scale_is_the_generators():
    """size=auto scales to ``TRAINING_PIXELS_PER_METRE``: the pixels per metre of the training views,
    i.e. the Cornell-style cameras' fx over their distance to the objects, zoomed by the 85 % crop."""
    from service.runner import TRAINING_PIXELS_PER_METRE
    from training.data.augment import AugmentConfig
    from training.synthetic.scene import _sample_camera

    rng = np.random.default_rng(0)
    cameras = [_sample_camera(rng, "cornell", 640, 480) for _ in range(2000)]
    seen = [c.fx / np.linalg.norm(c.centre) / AugmentConfig().crop_fraction for c in cameras]  # objects at the origin
    assert abs(np.median(seen) / TRAINING_PIXELS_PER_METRE - 1) < 0.05, np.median(seen)


def test_the_services_training_frame_width_is_the_generators():
    """roi=peak without intrinsics scales its windows by the width over ``TRAINING_FRAME_WIDTH``: the
    training frames' width, at which the generator's focal lengths are given (they scale with it)."""
    from service.runner import TRAINING_FRAME_WIDTH
    from training.data.cornell import CORNELL_SHAPE
    from training.synthetic.scene import _sample_camera

    assert TRAINING_FRAME_WIDTH == CORNELL_SHAPE[1]
    at_training, twice = (_sample_camera(np.random.default_rng(3), "cornell", TRAINING_FRAME_WIDTH * k, 480 * k)
                          for k in (1, 2))
    assert twice.fx == pytest.approx(2 * at_training.fx) and twice.fy == pytest.approx(2 * at_training.fy)
