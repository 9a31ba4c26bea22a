import numpy as np
import pytest

from grasp.constants import CHANNELS
from grasp.inputs import hole_mask, inpaint_depth, make_input


def _scene(h=48, w=64):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    depth = (0.8 + 0.001 * xx + 0.002 * yy).astype(np.float32)  # a tilted plane
    return rgb, depth


def test_inpaint_fills_every_kind_of_hole_and_keeps_measured_pixels():
    _, depth = _scene()
    holed = depth.copy()
    holed[10:14, 20:26] = 0.0
    holed[30, 5] = np.nan
    holed[0, 0] = np.inf
    holed[40:48, 60:64] = -1.0  # a corner hole (Jacquard's stereo depth marks holes with -1)
    filled = inpaint_depth(holed)
    assert filled.dtype == np.float32 and np.isfinite(filled).all() and (filled > 0).all()
    valid = ~hole_mask(holed)
    np.testing.assert_array_equal(filled[valid], holed[valid])
    # On a smooth plane the filled values are close to the truth.
    assert np.abs(filled - depth).max() < 0.02
    assert inpaint_depth(depth) is not depth and np.array_equal(inpaint_depth(depth), depth)


def test_inpaint_rejects_empty_depth():
    with pytest.raises(ValueError, match="depth has no valid pixel"):
        inpaint_depth(np.zeros((8, 8), np.float32))
    with pytest.raises(ValueError, match="depth has no valid pixel"):
        inpaint_depth(np.full((8, 8), np.nan, np.float32))
    with pytest.raises(ValueError, match="2-D"):
        inpaint_depth(np.zeros((2, 8, 8)))


def test_make_input_channels_and_normalisation():
    rgb, depth = _scene()
    x = make_input(rgb, depth)
    assert x.shape == (len(CHANNELS), 48, 64) and x.dtype == np.float32
    assert CHANNELS[0] == "depth"
    expected_depth = depth - depth.astype(np.float64).mean()
    np.testing.assert_allclose(x[0], expected_depth, atol=1e-6)
    for channel in range(3):  # R, G, B in that order, each centred on its own mean
        expected = rgb[:, :, channel] / 255.0 - (rgb[:, :, channel] / 255.0).mean()
        np.testing.assert_allclose(x[1 + channel], expected, atol=1e-6)
        assert abs(x[1 + channel].mean()) < 1e-6


def test_make_input_clips_depth_and_fills_holes():
    rgb, depth = _scene()
    depth[:, :10] = 5.0  # far away: clipped at +1
    depth[20, 20] = 0.0
    x = make_input(rgb, depth)
    assert x[0].max() == pytest.approx(1.0) and np.isfinite(x).all()


def test_make_input_validates():
    rgb, depth = _scene()
    with pytest.raises(ValueError, match="same size"):
        make_input(rgb, depth[:, :-1])
    with pytest.raises(ValueError, match="uint8"):
        make_input(rgb.astype(np.float32), depth)
    with pytest.raises(ValueError, match="H x W x 3"):
        make_input(rgb[:, :, 0], depth)
    with pytest.raises(ValueError, match="numeric"):
        make_input(rgb, depth.astype(str))
