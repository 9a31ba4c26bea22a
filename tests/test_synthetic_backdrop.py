"""The generator's optional backdrops: coloured tables, and clutter level with the table beyond its edge."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from training.synthetic import SceneConfig, generate_scene, scene_seed
from training.synthetic.__main__ import main
from training.synthetic.scene import _Backdrop, _background, _sample_camera, _target

SEEDS = [scene_seed(11, i) for i in range(4)]


def test_backdrops_keep_the_camera_and_the_objects_of_the_seed():
    for seed in SEEDS:
        plain = generate_scene(SceneConfig(), seed)
        dressed = generate_scene(SceneConfig(coloured_table_prob=1.0, level_surround_prob=1.0), seed)
        assert np.array_equal(plain.camera.centre, dressed.camera.centre)
        assert np.array_equal(plain.camera.rotation, dressed.camera.rotation) and plain.camera.fx == dressed.camera.fx
        assert plain.kinds == dressed.kinds
        assert not np.array_equal(plain.rgb, dressed.rgb)


def test_level_surround_is_level_with_the_table_and_never_the_floor():
    for i in range(6):
        rng = np.random.default_rng(i)
        camera = _sample_camera(rng, "cornell", 640, 480)
        dirs = camera.ray_directions()
        level = _Backdrop(np.random.default_rng(i), coloured_table=False, level_surround=True)
        t, surface, _ = _background(rng, camera, dirs, _target(camera), level)
        assert not (surface == 1).any()
        beyond = (surface == 3) & (t < 4.0)
        assert beyond.mean() > 0.02  # the smaller table's edge is in view
        height = camera.centre[2] + t[beyond] * dirs[..., 2][beyond]  # rays have unit camera-z: t is z-depth
        assert height.min() >= -0.0101 and height.max() <= 1e-4


def test_the_default_floor_lies_well_below_the_table():
    seen = 0
    for i in range(8):
        rng = np.random.default_rng(i)
        camera = _sample_camera(rng, "cornell", 640, 480)
        dirs = camera.ray_directions()
        t, surface, _ = _background(rng, camera, dirs, _target(camera), _Backdrop(np.random.default_rng(i)))
        assert not (surface == 3).any()
        floor = (surface == 1) & (t < 4.0)
        seen += bool(floor.any())
        if floor.any():
            assert (camera.centre[2] + t[floor] * dirs[..., 2][floor]).max() <= -0.3 + 1e-4
    assert seen >= 4  # the floor is in view in most of these scenes: the bound above was checked


def _background_saturation(scene) -> float:
    hsv = cv2.cvtColor(scene.rgb, cv2.COLOR_RGB2HSV)
    h, w = scene.labels.shape
    centre = np.zeros((h, w), bool)
    centre[h // 4: 3 * h // 4, w // 4: 3 * w // 4] = True
    return float(np.median(hsv[..., 1][centre & (scene.labels == 0)])) / 255


def test_coloured_tables_are_saturated():
    coloured = [_background_saturation(generate_scene(SceneConfig(coloured_table_prob=1.0), s)) for s in SEEDS]
    plain = [_background_saturation(generate_scene(SceneConfig(), s)) for s in SEEDS]
    assert min(coloured) > 0.3, coloured
    assert np.median(plain) < np.median(coloured)


@pytest.mark.parametrize("field", ["coloured_table_prob", "level_surround_prob"])
@pytest.mark.parametrize("value", [-0.1, 1.5])
def test_shares_outside_zero_to_one_are_refused(field, value):
    with pytest.raises(ValueError, match=field):
        SceneConfig(**{field: value})


def test_cli_refuses_a_share_outside_its_range(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:  # argparse's error, before any scene is made
        main(["--out", str(tmp_path / "out"), "--n", "1", "--level-surround", "2"])
    assert exit_info.value.code == 2
    assert "argument --level-surround: must be in [0, 1], got 2" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
