import numpy as np
import pytest

from grasp.imageio import decode_depth, decode_rgb, read_depth, read_rgb, write_depth_tiff, write_rgb


def test_rgb_round_trip_keeps_rgb_order(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # pure red
    write_rgb(tmp_path / "a.png", rgb)
    back = read_rgb(tmp_path / "a.png")
    assert back.dtype == np.uint8 and back.shape == (4, 5, 3)
    assert (back[..., 0] == 200).all() and (back[..., 1:] == 0).all()


def test_depth_tiff_round_trip_is_exact_and_lzw(tmp_path):
    depth = np.random.default_rng(0).uniform(0.3, 2.0, (30, 40)).astype(np.float32)
    depth[3, 4] = np.nan
    path = tmp_path / "sub" / "d.tiff"
    write_depth_tiff(path, depth)
    back = read_depth(path)
    assert back.dtype == np.float32
    np.testing.assert_array_equal(back, depth)
    # libtiff stores the Compression tag (259) as 5 for LZW.
    raw = path.read_bytes()
    assert raw[:2] == b"II" and (b"\x03\x01\x03\x00\x01\x00\x00\x00\x05\x00" in raw)


def test_integer_depth_needs_a_scale(tmp_path):
    import cv2
    mm = np.full((6, 7), 750, np.uint16)
    cv2.imwrite(str(tmp_path / "z16.png"), mm)
    with pytest.raises(ValueError, match="depth_scale"):
        read_depth(tmp_path / "z16.png")
    np.testing.assert_allclose(read_depth(tmp_path / "z16.png", depth_scale=0.001), 0.75)


def test_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such image"):
        read_rgb(tmp_path / "missing.png")
    (tmp_path / "junk.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match="not a readable image"):
        read_rgb(tmp_path / "junk.png")
    with pytest.raises(ValueError, match="empty"):
        decode_rgb(b"")
    rgb = np.zeros((4, 4, 3), np.uint8)
    write_rgb(tmp_path / "c.png", rgb)
    with pytest.raises(ValueError, match="one channel"):
        read_depth(tmp_path / "c.png")
    with pytest.raises(ValueError, match="tiff"):
        write_depth_tiff(tmp_path / "d.png", np.zeros((2, 2)))


def test_real_samples_read(sample_data):
    scene = next((sample_data / "jacquard").glob("*/*_perfect_depth.tiff"))
    depth = read_depth(scene)
    assert depth.shape == (1024, 1024) and depth.dtype == np.float32
    assert 0.5 < float(np.median(depth)) < 3.0  # metres
    stereo = read_depth(str(scene).replace("perfect", "stereo"))
    assert stereo.shape == (1024, 1024)
    rgb = read_rgb(next((sample_data / "jacquard").glob("*/*_RGB.png")))
    assert rgb.shape == (1024, 1024, 3) and rgb.dtype == np.uint8
    cornell = read_depth(sample_data / "cornell" / "01" / "pcd0100d.tiff")
    assert cornell.shape == (480, 640)
    assert read_rgb(sample_data / "cornell" / "01" / "pcd0100r.png").shape == (480, 640, 3)
    assert decode_depth(scene.read_bytes()).shape == (1024, 1024)
