"""Test-time rotations (grasp.rotations): the maps of a turned input, turned back, are the maps of
the input; the runner's batched rotations are the average of the four turns run one by one."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from grasp.maps import GraspMaps, angle_agreement, decode, draw_targets, smooth_quality
from grasp.rectangle import Grasp
from grasp.rotations import AUTO_ROTATIONS_MAX_SIDE, auto_rotations, average, turned, turns_for, unturned

SHIPPED_ONNX = Path(__file__).resolve().parents[1] / "models" / "cffgn-synthetic.onnx"
GRASPS = [Grasp(40.3, 27.6, math.radians(25.0), 30.0, 12.0), Grasp(70.2, 44.1, math.radians(-70.0), 22.0, 9.0)]


def quarter_turn(height: int, width: int) -> np.ndarray:
    """The 2 x 3 affine that np.rot90 applies to pixel centres of an H x W image: (x, y) -> (y, W-1-x)."""
    return np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, width - 1.0]])


def targets_turned(grasps, shape, k):
    """Targets drawn in the frame of the image turned by k quarter turns."""
    h, w = shape
    for _ in range(k):
        grasps = [g.transformed(quarter_turn(h, w)) for g in grasps]
        h, w = w, h
    return draw_targets(grasps, (h, w))


@pytest.mark.parametrize("k", [0, 1, 2, 3])
def test_maps_of_a_turned_image_turned_back_are_the_maps_of_the_image(k):
    shape = (64, 96)  # not square: odd turns swap the sides
    original = draw_targets(GRASPS, shape)
    turned_maps = targets_turned(GRASPS, shape, k)
    assert turned_maps.shape == (shape if k % 2 == 0 else shape[::-1])
    back = unturned(turned_maps, k)
    for name in ("q", "cos2", "sin2", "width"):
        # Pixel centres map onto pixel centres, so only ties on a rectangle's boundary may differ.
        differ = np.abs(getattr(back, name) - getattr(original, name)) > 1e-5
        assert differ.mean() < 0.002, (name, int(differ.sum()))
    for found, expected in zip(decode(back, top_k=2), decode(original, top_k=2)):
        assert found.x == pytest.approx(expected.x, abs=0.5) and found.y == pytest.approx(expected.y, abs=0.5)
        assert math.cos(2 * (found.angle - expected.angle)) > math.cos(math.radians(2.0))


def test_a_model_blind_to_orientation_averages_its_angle_away():
    """A 'network' that predicts 30 degrees wherever it looks is 90 degrees off on odd turns: the
    four turned-back angle vectors cancel, while Q and the opening are kept."""
    blob = np.zeros((32, 32), np.float32)
    blob[12:20, 12:20] = 0.9  # symmetric under quarter turns
    constant = GraspMaps(blob, np.full_like(blob, math.cos(math.radians(60))),
                         np.full_like(blob, math.sin(math.radians(60))), np.full_like(blob, 0.2))
    merged = average([unturned(constant, k) for k in turns_for(4)])
    np.testing.assert_allclose(merged.q, blob, atol=1e-6)
    np.testing.assert_allclose(merged.width, 0.2, atol=1e-6)
    assert np.abs(merged.cos2).max() < 1e-6 and np.abs(merged.sin2).max() < 1e-6
    assert angle_agreement(merged).max() < 1e-5  # the views dispute the angle everywhere
    assert angle_agreement(constant) is None  # one view: nothing to agree on


def test_views_that_turn_with_the_image_agree_on_the_angle():
    shape = (64, 64)
    views = [unturned(targets_turned(GRASPS, shape, k), k) for k in turns_for(4)]
    merged = average(views)
    inside = draw_targets(GRASPS, shape).q > 0.5
    agreement = angle_agreement(merged)
    assert agreement.shape == shape and np.median(agreement[inside]) > 0.999
    assert 0.0 <= agreement.min() and agreement.max() <= 1.0


def two_blobs(disputed_q: float, agreed_q: float) -> list[GraspMaps]:
    """Four views of two square blobs: on the left one the views' angles alternate between 0 and
    90 degrees (they cancel), on the right one all four say 45 degrees."""
    q = np.zeros((48, 96), np.float32)
    q[16:32, 8:24], q[16:32, 64:80] = disputed_q, agreed_q
    views = []
    for k in range(4):
        cos2 = np.zeros_like(q)
        cos2[:, :48] = 1.0 if k % 2 == 0 else -1.0  # 2 * 0 deg / 2 * 90 deg
        sin2 = np.zeros_like(q)
        sin2[:, 48:] = 1.0  # 2 * 45 deg
        views.append(GraspMaps(q, cos2, sin2, np.full_like(q, 0.2)))
    return views


def test_decode_ranks_averaged_views_by_q_times_their_agreement():
    merged = average(two_blobs(disputed_q=0.9, agreed_q=0.7))
    best, second = decode(merged, top_k=2)
    assert best.x > 48 and best.quality == pytest.approx(0.7, abs=0.02)  # the agreed blob wins
    assert math.degrees(best.angle) == pytest.approx(45.0, abs=1.0)
    assert second.x < 48 and second.quality < 0.1  # 0.9 x (near) no agreement
    for g in (best, second):  # decode computes at its peaks what angle_agreement gives over the map
        r, c = round(g.y), round(g.x)
        assert g.quality == pytest.approx(float(smooth_quality(merged.q)[r, c] * angle_agreement(merged)[r, c]),
                                          rel=1e-4, abs=1e-6)
    # Without the agreement (one view's maps), the higher Q comes first as always.
    plain = decode(GraspMaps(merged.q, merged.cos2, merged.sin2, merged.width), top_k=2)
    assert plain[0].x < 48 and plain[0].quality == pytest.approx(0.9, abs=0.02)
    # The crop a runner makes keeps the views' lengths with the maps.
    cropped = merged.cropped(40, 90)
    assert cropped.shape == (40, 90) and cropped.view_lengths.shape == (40, 90)
    with pytest.raises(ValueError, match="view_lengths"):
        GraspMaps(merged.q, merged.cos2, merged.sin2, merged.width, view_lengths=np.ones((3, 3)))


def test_turned_inputs_and_choices():
    tensor = np.arange(4 * 2 * 3, dtype=np.float32).reshape(4, 2, 3)
    assert turned(tensor, 1).shape == (4, 3, 2) and turned(tensor, 1).flags.c_contiguous
    np.testing.assert_array_equal(turned(turned(tensor, 1), 3), tensor)
    assert turns_for(1) == (0,) and turns_for(4) == (0, 1, 2, 3)
    for bad in (0, 2, 3, 8):
        with pytest.raises(ValueError, match="rotations must be one of"):
            turns_for(bad)
    with pytest.raises(ValueError):
        average([])


@pytest.mark.parametrize("shape", [(224, 224), (224, 288)])
def test_the_runner_averages_the_four_turns(shape):
    from service.runner import GraspRunner

    runner = GraspRunner(SHIPPED_ONNX, threads=1)
    rng = np.random.default_rng(3)
    tensor = rng.normal(size=(4, *shape)).astype(np.float32)
    merged = runner.infer(tensor, rotations=4)
    one_by_one = average([unturned(runner.infer(turned(tensor, k)), k) for k in range(4)])
    assert merged.shape == shape
    for name in ("q", "cos2", "sin2", "width"):
        np.testing.assert_allclose(getattr(merged, name), getattr(one_by_one, name), atol=1e-5)
    plain = runner.infer(tensor)
    assert np.abs(plain.q - merged.q).max() > 1e-3  # the turns do change the maps of this network


def test_a_fixed_non_square_model_refuses_rotations(tmp_path):
    from service.runner import GraspRunner, PredictionError, Roi
    from tests.support.service import build_controlled_model, disc_scene

    runner = GraspRunner(build_controlled_model(tmp_path / "fixed.onnx", height=224, width=288), threads=1)
    rgb, depth = disc_scene(centre=(150, 110))
    roi = Roi(0, 0, 288, 224)
    assert runner.predict(rgb, depth, roi, 288, rotations=1).grasps  # the size it was built for
    with pytest.raises(PredictionError, match="use rotations=1") as refused:
        runner.predict(rgb, depth, roi, 288, rotations=4)
    assert refused.value.code == "unsupported_rotations"
    assert runner.predict(rgb, depth, roi, 288, rotations="auto").rotations == 1  # auto never asks for it


def test_a_model_with_a_batch_of_one_runs_the_turns_one_after_another(tmp_path):
    from service.runner import GraspRunner, Roi
    from tests.support.service import build_controlled_model, disc_scene

    single = GraspRunner(build_controlled_model(tmp_path / "b1.onnx", batch=1), threads=1)
    any_batch = GraspRunner(build_controlled_model(tmp_path / "bn.onnx"), threads=1)
    rgb, depth = disc_scene(centre=(330, 250))
    window = Roi(208, 128, 224, 224)
    turned_once = single.predict(rgb, depth, window, 224, top_k=3, rotations="auto")
    assert turned_once.rotations == 4
    assert turned_once.grasps == any_batch.predict(rgb, depth, window, 224, top_k=3, rotations=4).grasps


def test_auto_turns_inputs_the_size_of_the_training_views_only():
    from service.runner import GraspRunner, Roi
    from tests.support.service import disc_scene

    assert AUTO_ROTATIONS_MAX_SIDE == 256
    assert [auto_rotations(s) for s in [(224, 224), (256, 192), (96, 96), (288, 224), (480, 640)]] == [4, 4, 4, 1, 1]
    runner = GraspRunner(SHIPPED_ONNX, threads=1)
    rgb, depth = disc_scene(centre=(330, 250))
    window, frame = Roi(208, 128, 224, 224), Roi(0, 0, 640, 480)
    for roi, size, expected in [(window, 224, 4), (frame, 256, 4), (frame, 288, 1), (frame, 640, 1)]:
        assert runner.predict(rgb, depth, roi, size, top_k=3, rotations="auto").rotations == expected, (roi, size)
    auto = runner.predict(rgb, depth, window, 224, top_k=3, rotations="auto")
    assert auto.grasps == runner.predict(rgb, depth, window, 224, top_k=3, rotations=4).grasps
    plain = runner.predict(rgb, depth, frame, 640, top_k=3, rotations="auto")
    assert plain.grasps == runner.predict(rgb, depth, frame, 640, top_k=3, rotations=1).grasps


@pytest.mark.parametrize("k", [1, 2, 3])
def test_training_turn_consistency_is_zero_for_the_maps_of_turned_grasps_and_not_for_an_unturned_angle(k):
    torch = pytest.importorskip("torch")
    from training.train import turn_consistency_loss

    shape = (64, 64)  # training views are square: the turned batch stacks with the view's
    def as_pred(maps):
        return tuple(torch.from_numpy(np.ascontiguousarray(a))[None, None] for a in maps.to_array())

    original, turned_maps = draw_targets(GRASPS, shape), targets_turned(GRASPS, shape, k)
    # Only ties on a rectangle's boundary differ (as above): a few pixels' worth of squared error.
    assert float(turn_consistency_loss(as_pred(original), as_pred(turned_maps), k)) < 0.01
    same_angle = GraspMaps(*(np.rot90(a, k) for a in original.to_array()))  # pixels turned, angle not
    wrong = float(turn_consistency_loss(as_pred(original), as_pred(same_angle), k))
    assert (wrong > 0.01) == (k % 2 == 1)  # a half turn leaves the doubled angle as it is


def test_the_teacher_target_is_what_the_service_makes_of_four_turns():
    torch = pytest.importorskip("torch")
    from grasp.maps import _agreement
    from grasp.rotations import average, unturned
    from training.model import build_model
    from training.train import turned_teacher_targets

    torch.manual_seed(0)
    teacher = build_model("cffgn").eval()
    x = torch.randn(2, 4, 64, 64)
    target = turned_teacher_targets(teacher, x).numpy()
    plain = turned_teacher_targets(teacher, x, agreement=False).numpy()
    for i in range(2):
        views = []
        for k in range(4):
            with torch.no_grad():
                out = teacher(torch.rot90(x[i:i + 1], k, dims=(2, 3)))
            views.append(unturned(GraspMaps(*(o[0, 0].numpy() for o in out)), k))
        mean = average(views)
        expected_q = mean.q * _agreement(np.hypot(mean.cos2, mean.sin2), mean.view_lengths)
        for got, want in zip(target[i], (expected_q, mean.cos2, mean.sin2, mean.width)):
            np.testing.assert_allclose(got, want, atol=1e-5)
        np.testing.assert_allclose(plain[i, 0], mean.q, atol=1e-5)
        np.testing.assert_allclose(plain[i, 1:], target[i, 1:], atol=1e-6)
    assert (target[:, 0] <= torch.stack([teacher(torch.rot90(x, k, dims=(2, 3)))[0] for k in range(4)]).max().item() + 1e-6).all()
