"""The generator's packaged-goods boxes (``--large-boxes``): cereal and popcorn boxes, any side up."""
from __future__ import annotations

import numpy as np
import pytest

from training.synthetic import SceneConfig, generate_scene, scene_seed
from training.synthetic.__main__ import main
from training.synthetic.objects import sample_object


def _boxes(large_box_prob: float, n: int = 300):
    rng = np.random.default_rng(4)
    return [sample_object(rng, "box", large_box_prob=large_box_prob).params for _ in range(n)]


def _sides(p):
    return 2 * p["half_a"], 2 * p["half_b"], p["h"]


def test_large_boxes_stand_lie_on_a_side_or_lie_flat():
    sides = np.array([_sides(p) for p in _boxes(1.0)])
    a, b, h = sides.T
    assert (a >= b).all()
    assert sides.min() >= 0.03 - 1e-9 and sides.max() <= 0.30 + 1e-9
    # Every side comes up in about a third of the draws: standing (the long side up), on a side,
    # and flat (the thin side up).
    assert 0.2 < np.mean(h >= 0.12) and 0.2 < np.mean(h <= 0.08)
    assert h.max() > 0.25 and a.max() > 0.25


def test_the_small_boxes_stay_small_without_the_option():
    a, b, h = np.array([_sides(p) for p in _boxes(0.0)]).T
    assert h.max() <= 0.08 and a.max() <= 0.20 and b.max() <= 0.09


def test_without_the_option_nothing_more_is_drawn():
    """Scenes made before the option existed stay byte for byte what they were: with share 0 the
    box draws no extra number (a tiny share draws one, and its box differs)."""
    off = sample_object(np.random.default_rng(9), "box", large_box_prob=0.0)
    tiny = sample_object(np.random.default_rng(9), "box", large_box_prob=1e-12)
    assert off.params != tiny.params
    assert sample_object(np.random.default_rng(9), "box").params == off.params
    # Other kinds never draw for it.
    mug = sample_object(np.random.default_rng(9), "mug", large_box_prob=0.7)
    assert mug.params == sample_object(np.random.default_rng(9), "mug").params


def test_a_standing_box_is_labelled_across_its_top():
    """Scene 7 of seed 3 (one large box, found by search) stands 14-15 cm tall: its labels lie on the
    top, where the depth is that far above the table, and each fits the gripper."""
    config = SceneConfig(large_box_prob=1.0, objects_max=1)
    scene = generate_scene(config, scene_seed(3, 7))
    assert scene.kinds == ["box"] and scene.grasps
    rise = [scene.table_depth[int(g.y), int(g.x)] - scene.depth_perfect[int(g.y), int(g.x)] for g in scene.grasps]
    assert min(rise) > 0.12
    assert max(g.length for g in scene.grasps) <= config.gripper.max_opening_px  # the opening, in px at 640


def test_large_boxes_share_is_checked():
    with pytest.raises(ValueError, match="large_box_prob"):
        SceneConfig(large_box_prob=1.5)


def test_cli_refuses_a_large_boxes_share_outside_its_range(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--out", str(tmp_path / "out"), "--n", "1", "--large-boxes", "-0.5"])
    assert exit_info.value.code == 2
    assert "argument --large-boxes: must be in [0, 1], got -0.5" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
