import math

import cv2
import numpy as np
import pytest

from grasp.metric import angle_difference
from grasp.rectangle import Grasp
from training.data.augment import (AugmentConfig, compose, random_affine, random_colour, random_colour_dropout,
                                   random_colour_patches, random_depth_tilt, warp_sample)
from training.data.base import Sample
from training.data.torch_dataset import GraspTorchDataset


def _object_scene(h=240, w=320):
    """An elongated object (rotated ellipse) on a table, with grasps across it."""
    mask = np.zeros((h, w), np.uint8)
    cv2.ellipse(mask, (170, 110), (70, 22), -25, 0, 360, 1, -1)
    rgb = np.full((h, w, 3), 40, np.uint8)
    rgb[mask > 0] = (200, 60, 30)
    depth = np.where(mask > 0, 0.65, 0.7).astype(np.float32)
    axis = math.radians(25)  # ellipse long axis, counter-clockwise as seen
    grasps = [Grasp(170 + t * math.cos(axis), 110 - t * math.sin(axis), axis + math.pi / 2, 60, 15)
              for t in (-40, -15, 0, 20, 45)]
    return rgb, depth, mask, grasps


def test_grasp_centres_stay_on_the_object():
    rgb, depth, mask, grasps = _object_scene()
    for seed in range(40):
        affine = random_affine(np.random.default_rng(seed), (240, 320))
        out_rgb, out_depth, out_grasps = warp_sample(rgb, depth, grasps, affine, (240, 320))
        out_mask = cv2.warpAffine(mask, affine, (320, 240), flags=cv2.INTER_NEAREST)
        assert out_grasps, "some grasps stay in view"
        for g in out_grasps:
            r, c = int(round(g.y)), int(round(g.x))
            assert out_mask[r, c] == 1, (seed, g)
            assert out_depth[r, c] == pytest.approx(0.65)  # the depth moved with the object
            assert tuple(out_rgb[r, c]) == (200, 60, 30)  # and so did the colour


def test_grasps_stay_across_the_object():
    # The opening axis stays perpendicular to the object's long axis through flips and rotations.
    rgb, depth, mask, grasps = _object_scene()
    for seed in range(20):
        affine = random_affine(np.random.default_rng(seed), (240, 320))
        _, _, out_grasps = warp_sample(rgb, depth, grasps, affine, (240, 320))
        out_mask = cv2.warpAffine(mask, affine, (320, 240), flags=cv2.INTER_NEAREST)
        ys, xs = np.nonzero(out_mask)
        cov = np.cov(np.stack([xs, -ys]))  # y up, to get a counter-clockwise angle
        eigvals, eigvecs = np.linalg.eigh(cov)
        long_axis = math.atan2(eigvecs[1, 1], eigvecs[0, 1])
        for g in out_grasps:
            assert angle_difference(g.angle, long_axis + math.pi / 2) < math.radians(4)


def test_augmentation_parameters_are_within_range():
    config = AugmentConfig()
    flips, angles, scales = 0, [], []
    for seed in range(300):
        a = random_affine(np.random.default_rng(seed), (224, 224), config)
        det = np.linalg.det(a[:, :2])
        flips += det < 0
        scale = math.sqrt(abs(det))
        scales.append(scale)
        g = Grasp(111.5, 111.5, 0.0, 10, 4).transformed(a)
        angle = math.degrees(g.angle) if det > 0 else -math.degrees(g.angle)
        angles.append(angle)
    assert 100 < flips < 200  # p = 0.5
    assert max(abs(x) for x in angles) <= 30.0 + 1e-6 and max(abs(x) for x in angles) > 25
    assert np.allclose(scales, 1 / 0.85)


def test_same_seed_same_augmentation_and_identity_when_disabled():
    a = random_affine(np.random.default_rng(5), (100, 100))
    b = random_affine(np.random.default_rng(5), (100, 100))
    np.testing.assert_array_equal(a, b)
    none = AugmentConfig(max_rotation_deg=0, crop_fraction=1.0, flip_probability=0)
    np.testing.assert_allclose(random_affine(np.random.default_rng(0), (100, 100), none), np.eye(3)[:2], atol=1e-12)


def test_compose_order_and_config_validation():
    shift = np.array([[1.0, 0, 5], [0, 1, 0]])
    double = np.array([[2.0, 0, 0], [0, 2, 0]])
    g = Grasp(1, 1, 0, 2, 2).transformed(compose(shift, double))
    assert (g.x, g.y) == (12, 2)  # shift first, then scale
    with pytest.raises(ValueError, match="crop_fraction"):
        AugmentConfig(crop_fraction=0)
    with pytest.raises(ValueError, match="flip_probability"):
        AugmentConfig(flip_probability=2)


def test_depth_tilt_adds_a_plane_within_the_bound_and_keeps_holes():
    depth = np.full((64, 96), 0.8, np.float32)
    depth[10:14, 20:30] = 0.0
    depth[40, 50] = np.nan
    for seed in range(20):
        out = random_depth_tilt(np.random.default_rng(seed), depth, 0.3)
        assert (out[10:14, 20:30] == 0).all() and np.isnan(out[40, 50])
        change = out - depth
        valid = np.isfinite(change) & (depth > 0)
        assert np.abs(change[valid]).max() <= 0.3 + 1e-6
        # A plane: constant steps along rows and columns.
        rows = np.diff(change[20:30, :], axis=1)
        assert np.allclose(rows, rows[0, 0], atol=1e-5)
        cols = np.diff(change[:, 60:70], axis=0)
        assert np.allclose(cols[15:35], cols[16, 0], atol=1e-5)
    assert random_depth_tilt(np.random.default_rng(0), depth, 0.0) is depth


class _OneSample:
    """A dataset of one sample, for ``GraspTorchDataset``."""

    names, object_ids = ["a"], [None]

    def __init__(self, rgb, depth, grasps):
        self.sample = Sample(rgb, depth, grasps, "a", None)

    def __len__(self):
        return 1

    def __getitem__(self, i):
        return self.sample


def test_depth_tilt_is_only_a_training_augmentation():
    rgb, depth, _, grasps = _object_scene()
    one = _OneSample(rgb, depth, grasps)
    tilted = GraspTorchDataset(one, crop="grasps", size=128, augment=AugmentConfig(depth_tilt_m=0.4), seed=3)
    plain = GraspTorchDataset(one, crop="grasps", size=128, augment=AugmentConfig(), seed=3)
    a, b = tilted.view(0).depth, plain.view(0).depth
    assert a.shape == b.shape and not np.allclose(a, b)  # same geometry, tilted depth
    assert np.array_equal(tilted.view(0, augmented=False).depth, plain.view(0, augmented=False).depth)
    with pytest.raises(ValueError, match="depth_tilt_m"):
        AugmentConfig(depth_tilt_m=-0.1)


def test_colour_jitter_casts_colour_within_its_range_and_keeps_grey_grey():
    rgb = np.full((8, 8, 3), 100, np.uint8)
    rgb[:4] = (200, 50, 20)
    seen = set()
    for seed in range(20):
        out = random_colour(np.random.default_rng(seed), rgb, 0.3)
        assert out.dtype == np.uint8 and out.shape == rgb.shape
        grey = out[4:].astype(int)
        # A white-balance gain turns grey into a tint, never more than the gains allow.
        assert ((grey >= 100 * 0.7 * 0.7 - 1) & (grey <= 100 * 1.3 * 1.3 + 1)).all()
        seen.add(tuple(out[0, 0]))
    assert len(seen) == 20  # every draw casts differently
    assert random_colour(np.random.default_rng(0), rgb, 0.0) is rgb
    with pytest.raises(ValueError, match="colour_jitter"):
        AugmentConfig(colour_jitter=1.0)


def test_scale_jitter_zooms_in_and_out_within_its_range():
    config = AugmentConfig(scale_jitter=0.25)
    scales = [math.sqrt(abs(np.linalg.det(random_affine(np.random.default_rng(seed), (224, 224), config)[:, :2])))
              for seed in range(300)]
    low, high = 1 / (0.85 * 1.25), 1.25 / 0.85
    assert low - 1e-9 <= min(scales) < low * 1.05 and high / 1.05 < max(scales) <= high + 1e-9
    assert min(scales) < 1.0  # a zoom out: objects smaller than in the source
    with pytest.raises(ValueError, match="scale_jitter"):
        AugmentConfig(scale_jitter=1.0)


def test_max_shift_moves_the_objects_off_the_centre_within_its_range():
    fixed = dict(max_rotation_deg=0.0, crop_fraction=1.0, flip_probability=0.0)
    moves = np.array([random_affine(np.random.default_rng(seed), (224, 224), AugmentConfig(max_shift=0.25, **fixed))[:, 2]
                      for seed in range(300)])
    assert np.abs(moves).max() <= 0.25 * 224 + 1e-9 and np.abs(moves).max(axis=0).min() > 0.9 * 0.25 * 224
    assert (moves < 0).any(axis=0).all() and (moves > 0).any(axis=0).all()  # both ways on both axes
    # Without it every draw repeats: a run that leaves it at 0 augments as before.
    np.testing.assert_array_equal(random_affine(np.random.default_rng(3), (224, 224), AugmentConfig()),
                                  random_affine(np.random.default_rng(3), (224, 224), AugmentConfig(max_shift=0.0)))
    # The grasps move with the pixels (the object stays under them off the centre too).
    rgb, depth, mask, grasps = _object_scene()
    for seed in range(10):
        affine = random_affine(np.random.default_rng(seed), (240, 320), AugmentConfig(max_shift=0.3))
        _, _, out_grasps = warp_sample(rgb, depth, grasps, affine, (240, 320))
        out_mask = cv2.warpAffine(mask, affine, (320, 240), flags=cv2.INTER_NEAREST)
        assert all(out_mask[int(round(g.y)), int(round(g.x))] == 1 for g in out_grasps)
    with pytest.raises(ValueError, match="max_shift"):
        AugmentConfig(max_shift=0.6)


def test_colour_dropout_greys_out_about_its_share_of_views_and_nothing_else():
    from grasp.inputs import make_input

    rgb, depth, _, _ = _object_scene()
    dropped = [not np.array_equal(random_colour_dropout(np.random.default_rng(seed), rgb, 0.3), rgb)
               for seed in range(400)]
    assert 0.22 < np.mean(dropped) < 0.38
    grey = next(random_colour_dropout(np.random.default_rng(s), rgb, 0.3) for s, d in enumerate(dropped) if d)
    assert grey.dtype == np.uint8 and grey.shape == rgb.shape and np.ptp(grey) == 0
    x = make_input(grey, depth)
    assert np.abs(x[1:]).max() < 1e-6 and np.array_equal(x[0], make_input(rgb, depth)[0])  # depth alone remains
    assert random_colour_dropout(np.random.default_rng(0), rgb, 0.0) is rgb
    with pytest.raises(ValueError, match="colour_dropout"):
        AugmentConfig(colour_dropout=1.5)


def test_random_windows_land_anywhere_and_keep_the_grasps_inside_them():
    rgb, depth, _, grasps = _object_scene(h=480, w=640)
    one = _OneSample(rgb, depth, grasps)
    no_turns = dict(max_rotation_deg=0.0, crop_fraction=1.0, flip_probability=0.0)
    windows = GraspTorchDataset(one, crop="grasps", size=128, augment=AugmentConfig(random_window=1.0, **no_turns))
    centred = GraspTorchDataset(one, crop="grasps", size=128, augment=AugmentConfig(**no_turns))
    lefts, emptied = set(), 0
    for epoch in range(40):
        windows.set_epoch(epoch)
        view = windows.view(0)
        left, top = -view.affine[0, 2], -view.affine[1, 2]
        assert 0 <= left <= 640 - 128 and 0 <= top <= 480 - 128
        lefts.add(round(left))
        inside = [g for g in grasps if left - 0.5 <= g.x < left + 127.5 and top - 0.5 <= g.y < top + 127.5]
        assert len(view.grasps) == len(inside)
        emptied += not view.grasps
    assert len(lefts) > 20 and emptied > 10  # spread over the image; most windows hold no grasp
    assert np.array_equal(centred.view(0).affine, windows.view(0, augmented=False).affine)  # tests: on the grasps
    with pytest.raises(ValueError, match="random_window"):
        AugmentConfig(random_window=-0.1)


def test_colour_patches_paint_flat_shapes_on_the_colour_alone():
    rgb, depth, _, _ = _object_scene()
    painted = [random_colour_patches(np.random.default_rng(seed), rgb, 0.5) for seed in range(200)]
    changed = [p for p in painted if not np.array_equal(p, rgb)]
    assert 70 < len(changed) < 130 and rgb.max() == 200  # about half; the input is left as it was
    fractions = [float((p != rgb).any(axis=2).mean()) for p in changed]
    assert 0.005 < min(fractions) and max(fractions) < 0.9  # shapes, not the whole view
    assert random_colour_patches(np.random.default_rng(0), rgb, 0.0) is rgb
    with pytest.raises(ValueError, match="colour_patches"):
        AugmentConfig(colour_patches=2.0)
    with pytest.raises(ValueError, match="colour_patches must be a number"):
        AugmentConfig(colour_patches="0.5")
