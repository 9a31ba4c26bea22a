import math

import numpy as np
import pytest

from grasp.imageio import read_depth, write_depth_tiff, write_rgb
from grasp.metric import iou
from grasp.rectangle import Grasp
from training.data.base import GraspDataset
from training.data.cornell import (CornellDataset, cache_depth, main as cornell_main, pcd_to_depth,
                                   read_cornell_rectangles, read_object_ids)
from training.data.jacquard import JacquardDataset, read_jacquard_grasps, resize_depth


# ----------------------------------------------------------------------------- writers of small data
def _write_cpos(path, grasps, extra_nan=0):
    lines = []
    for g in grasps:
        lines += [f"{x:.3f} {y:.3f}" for x, y in g.corners()]
    lines += ["NaN NaN"] * 4 * extra_nan
    path.write_text("\n".join(lines) + "\n")


def _write_pcd(path, depth_m):
    """ASCII PCD in Cornell's frame (x forward, mm): every pixel with depth > 0 at its range."""
    rows, cols = np.nonzero(depth_m > 0)
    lines = ["# .PCD v.7 - Point Cloud Data file format", "FIELDS x y z rgb index", "SIZE 4 4 4 4 4",
             "TYPE F F F F U", "COUNT 1 1 1 1 1", f"WIDTH {len(rows)}", "HEIGHT 1",
             "VIEWPOINT 0 0 0 1 0 0 0", f"POINTS {len(rows)}", "DATA ascii"]
    for r, c in zip(rows, cols):
        rng_mm = depth_m[r, c] * 1000.0
        # Split the range into forward / side / up parts: only their norm is the depth.
        x, y, z = rng_mm * 0.96, rng_mm * 0.28, 0.0
        lines.append(f"{x:.4f} {y:.4f} {z:.4f} 0 {r * 640 + c}")
    path.write_text("\n".join(lines) + "\n")


def _cornell_folder(root, numbers=(100, 101, 102), with_tiff=True):
    rng = np.random.default_rng(0)
    folder = root / "01"
    folder.mkdir(parents=True)
    for n in numbers:
        write_rgb(folder / f"pcd{n:04d}r.png", rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
        depth = np.full((480, 640), 0.7, np.float32)
        depth[:10] = 0.0
        if with_tiff:
            write_depth_tiff(folder / f"pcd{n:04d}d.tiff", depth)
        else:
            _write_pcd(folder / f"pcd{n:04d}.txt", depth)
        _write_cpos(folder / f"pcd{n:04d}cpos.txt", [Grasp(300 + n - 100, 250, 0.3, 50, 20), Grasp(320, 240, -1.0, 40, 15)],
                    extra_nan=1 if n == 101 else 0)
    return root


# ----------------------------------------------------------------------------- Cornell
def test_cornell_rectangles_parse_and_skip_nan(tmp_path):
    g = Grasp(100, 120, 0.4, 40, 16)
    _write_cpos(tmp_path / "a.txt", [g], extra_nan=2)
    grasps, skipped = read_cornell_rectangles(tmp_path / "a.txt")
    assert skipped == 2 and len(grasps) == 1
    assert iou(grasps[0], g) == pytest.approx(1.0, abs=1e-4)
    (tmp_path / "bad.txt").write_text("1 2\n3 4\n5 6\n")
    with pytest.raises(ValueError, match="multiple of 4"):
        read_cornell_rectangles(tmp_path / "bad.txt")
    (tmp_path / "bad2.txt").write_text("1 2 3\n")
    with pytest.raises(ValueError, match="bad2.txt:1"):
        read_cornell_rectangles(tmp_path / "bad2.txt")


def test_cornell_dataset_reads_folders(tmp_path):
    ds = CornellDataset(_cornell_folder(tmp_path))
    assert isinstance(ds, GraspDataset)
    assert len(ds) == 3 and ds.names == ["pcd0100", "pcd0101", "pcd0102"]
    assert ds.image_numbers == [100, 101, 102]
    assert ds.object_ids == [None, None, None]
    assert ds.skipped_rectangles == 1
    s = ds[1]
    assert s.rgb.shape == (480, 640, 3) and s.depth.dtype == np.float32
    assert len(s.grasps) == 2 and s.grasps[0].x == pytest.approx(301, abs=1e-3)
    assert ds[-1].name == "pcd0102"
    with pytest.raises(IndexError):
        ds[3]


def test_cornell_object_ids_from_z_txt(tmp_path):
    root = _cornell_folder(tmp_path)
    (root / "z.txt").write_text("100 7 mug\n101 7 mug\n102 9 pen\n")
    assert read_object_ids(root) == {100: "7", 101: "7", 102: "9"}
    assert CornellDataset(root).object_ids == ["7", "7", "9"]
    (root / "z.txt").write_text("100 7\n")
    with pytest.raises(ValueError, match="no object id for 2 images"):
        CornellDataset(root)
    (root / "z.txt").write_text("x 7\n")
    with pytest.raises(ValueError, match="z.txt:1"):
        read_object_ids(root)


def test_cornell_point_cloud_conversion_and_cache_cli(tmp_path, capsys):
    root = _cornell_folder(tmp_path, numbers=(100,), with_tiff=False)
    ds = CornellDataset(root)
    depth = ds[0].depth  # converted on the fly
    assert depth[10:, :].min() == pytest.approx(0.7, abs=1e-4) and depth[:10].max() == 0.0
    assert cornell_main(["cache", "--root", str(root)]) == 0
    assert "wrote 1" in capsys.readouterr().out
    np.testing.assert_allclose(read_depth(root / "01" / "pcd0100d.tiff"), depth)
    assert cache_depth(root, progress=False) == (0, 1)
    assert cornell_main(["cache", "--root", str(tmp_path / "nope")]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert cornell_main(["info", "--root", str(root)]) == 0
    assert "1 images, 2 positive rectangles" in capsys.readouterr().out


def test_pcd_errors(tmp_path):
    (tmp_path / "b.txt").write_text("FIELDS x y z rgb index\nDATA binary\n")
    with pytest.raises(ValueError, match="only ASCII"):
        pcd_to_depth(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text("FIELDS x y z rgb index\nDATA ascii\n1 2 3 0 999999999\n")
    with pytest.raises(ValueError, match="out of range"):
        pcd_to_depth(tmp_path / "c.txt")
    (tmp_path / "d.txt").write_text("hello\n")
    with pytest.raises(ValueError, match="not a PCD"):
        pcd_to_depth(tmp_path / "d.txt")


def test_cornell_missing_files_are_reported(tmp_path):
    with pytest.raises(ValueError, match="no Cornell images"):
        CornellDataset(tmp_path)
    root = _cornell_folder(tmp_path / "r")
    (root / "01" / "pcd0101cpos.txt").unlink()
    with pytest.raises(ValueError, match="pcd0101cpos.txt are missing"):
        CornellDataset(root)


def test_real_cornell_samples(sample_data, tmp_path):
    ds = CornellDataset(sample_data / "cornell")
    assert ds.names == ["pcd0100", "pcd0132"]
    # pcd0132cpos.txt holds 5 rectangles, 2 of them with NaN corners.
    assert ds.skipped_rectangles == 2
    assert [len(ds.grasps(i)) for i in range(2)] == [4, 3]
    s = ds[1]
    assert s.rgb.shape == (480, 640, 3) and s.depth.shape == (480, 640)
    assert all(g.is_valid for g in s.grasps)
    first = s.grasps[0]  # 283 287 / 284 315 / 313 314 / 312 286: opening ~28 px, jaw ~29 px
    assert first.length == pytest.approx(28.0, abs=0.1) and first.width == pytest.approx(29.0, abs=0.1)


def test_point_cloud_depth_matches_the_distributed_tiff(sample_data, tmp_path):
    # Three points of pcd0100.txt (public Cornell file; pixel index in the 5th field). The
    # distributed pcd0100d.tiff holds their Euclidean range in metres, as pcd_to_depth computes.
    points = [(1924.064, -647.111, -119.4176, 25547), (1924.412, -649.678, -119.7147, 25548),
              (1919.929, -650.5591, -116.9839, 25549)]
    text = "FIELDS x y z rgb index\nDATA ascii\n" + "".join(f"{x} {y} {z} 0 {i}\n" for x, y, z, i in points)
    (tmp_path / "pcd0100.txt").write_text(text)
    depth = pcd_to_depth(tmp_path / "pcd0100.txt")
    tiff = read_depth(sample_data / "cornell" / "01" / "pcd0100d.tiff")
    for *_, i in points:
        assert depth.flat[i] == pytest.approx(tiff.flat[i], abs=1e-6)
    assert (depth > 0).sum() == 3


# ----------------------------------------------------------------------------- Jacquard
def _jacquard_scene(folder, stem, grasps, size=64):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(1)
    write_rgb(folder / f"{stem}_RGB.png", rng.integers(0, 255, (size, size, 3), dtype=np.uint8))
    perfect = np.full((size, size), 1.5, np.float32)
    stereo = perfect.copy()
    stereo[:4, :4] = -1.0
    write_depth_tiff(folder / f"{stem}_perfect_depth.tiff", perfect)
    write_depth_tiff(folder / f"{stem}_stereo_depth.tiff", stereo)
    (folder / f"{stem}_grasps.txt").write_text("".join(f"{x};{y};{t};{o};{j}\n" for x, y, t, o, j in grasps))


def test_jacquard_grasps_convention(tmp_path):
    (tmp_path / "g.txt").write_text("470.1;253.9;68.26;25.5;25.6\n10;20;-30;40;8\n\n")
    a, b = read_jacquard_grasps(tmp_path / "g.txt")
    assert (a.x, a.y, a.length, a.width) == pytest.approx((470.1, 253.9, 25.5, 25.6))
    assert a.angle == pytest.approx(-math.radians(68.26))
    assert b.angle == pytest.approx(math.radians(30))
    (tmp_path / "bad.txt").write_text("1;2;3\n")
    with pytest.raises(ValueError, match="bad.txt:1"):
        read_jacquard_grasps(tmp_path / "bad.txt")


def test_jacquard_dataset_depth_kinds_and_resize(tmp_path):
    _jacquard_scene(tmp_path / "objA", "0_objA", [(32, 32, 0, 20, 10), (10, 50, 45, 12, 6)])
    _jacquard_scene(tmp_path / "objB", "3_objB", [(20, 20, 90, 16, 8)])
    ds = JacquardDataset(tmp_path)
    assert isinstance(ds, GraspDataset)
    assert ds.names == ["0_objA", "3_objB"] and ds.object_ids == ["objA", "objB"]
    s = ds[0]
    assert s.depth.min() == pytest.approx(1.5) and len(s.grasps) == 2
    assert JacquardDataset(tmp_path, depth="stereo")[0].depth.min() == -1.0
    half = JacquardDataset(tmp_path, depth="stereo", size=32)[0]
    assert half.rgb.shape == (32, 32, 3) and half.depth.shape == (32, 32)
    assert half.depth[:2, :2].max() == 0.0 and half.depth[5:, 5:].min() == pytest.approx(1.5)
    g = half.grasps[0]  # pixel centres: x' = (x + 0.5) / 2 - 0.5
    assert (g.x, g.y, g.length, g.width) == pytest.approx((15.75, 15.75, 10, 5))
    assert half.grasps[1].angle == pytest.approx(-math.radians(45))
    with pytest.raises(ValueError, match="depth must be one of"):
        JacquardDataset(tmp_path, depth="fake")
    (tmp_path / "objB" / "3_objB_grasps.txt").unlink()
    with pytest.raises(ValueError, match="3_objB_grasps.txt is missing"):
        JacquardDataset(tmp_path)


def test_resize_depth_ignores_holes():
    d = np.array([[1.0, 0.0], [np.nan, 3.0]], np.float32)
    assert resize_depth(d, (1, 1))[0, 0] == pytest.approx(2.0)
    assert resize_depth(np.zeros((4, 4), np.float32), (2, 2)).max() == 0.0


def test_real_jacquard_samples(sample_data):
    ds = JacquardDataset(sample_data / "jacquard")
    assert len(ds) == 2 and len(set(ds.object_ids)) == 2
    s = ds[0]
    assert s.rgb.shape == (1024, 1024, 3) and s.depth.shape == (1024, 1024)
    assert len(s.grasps) > 10 and all(g.is_valid for g in s.grasps)
    assert 0 <= min(g.x for g in s.grasps) and max(g.x for g in s.grasps) < 1024
    small = JacquardDataset(sample_data / "jacquard", depth="stereo", size=224)[0]
    assert small.rgb.shape == (224, 224, 3)
    assert small.grasps[0].x == pytest.approx((s.grasps[0].x + 0.5) * 224 / 1024 - 0.5)


# ----------------------------------------------------------------------------- torch wrapper
def test_torch_dataset_crops_around_the_grasps(tmp_path):
    torch = pytest.importorskip("torch")
    from training.data.torch_dataset import GraspTorchDataset
    ds = CornellDataset(_cornell_folder(tmp_path))
    test = GraspTorchDataset(ds, [0, 2], crop="grasps")
    x, target, i = test[1]
    assert x.shape == (4, 224, 224) and target.shape == (4, 224, 224) and i == 1
    assert x.dtype == torch.float32 and torch.isfinite(x).all()
    gts = test.ground_truth(1)
    # Grasps centred at (302, 250) and (320, 240): the window is centred on their mean (311, 245).
    assert gts[0].x == pytest.approx(302 - (311 - 112)) and gts[0].y == pytest.approx(250 - (245 - 112))
    assert target[0].sum() > 0 and target[0].max() == 1.0
    assert torch.equal(test[1][0], x)  # test mode is deterministic
    assert test.name(1) == "pcd0102"


def test_torch_dataset_augments_deterministically(tmp_path):
    pytest.importorskip("torch")
    from training.data.torch_dataset import GraspTorchDataset
    ds = CornellDataset(_cornell_folder(tmp_path))
    train = GraspTorchDataset(ds, crop="grasps", augment=True, seed=3)
    a, b = train[0][0], train[0][0]
    assert (a == b).all()
    train.set_epoch(1)
    assert not (train[0][0] == a).all()
    assert len(train.view(0).grasps) >= 1


def test_torch_dataset_resize_mode_on_jacquard(tmp_path):
    pytest.importorskip("torch")
    from training.data.torch_dataset import GraspTorchDataset
    _jacquard_scene(tmp_path / "objA", "0_objA", [(32, 32, 0, 20, 10)], size=448)
    data = GraspTorchDataset(JacquardDataset(tmp_path), crop="resize", size=224)
    x, target, _ = data[0]
    (g,) = data.ground_truth(0)
    assert (g.x, g.length) == pytest.approx((15.75, 10.0))
    assert target[3].max() == pytest.approx(10.0 / 150.0)
    with pytest.raises(ValueError, match="crop must be"):
        GraspTorchDataset(JacquardDataset(tmp_path), crop="centre")


def test_torch_dataset_on_real_cornell(sample_data):
    pytest.importorskip("torch")
    from training.data.torch_dataset import GraspTorchDataset
    from grasp.maps import GraspMaps, decode
    from grasp.metric import grasp_success
    ds = CornellDataset(sample_data / "cornell")
    test = GraspTorchDataset(ds, crop="grasps")
    for i in range(len(test)):
        x, target, _ = test[i]
        gts = test.ground_truth(i)
        assert len(gts) == len(ds.grasps(i))  # every rectangle's centre is inside the crop
        # The targets decode to a grasp that the metric accepts against the same ground truth.
        (best,) = decode(GraspMaps.from_array(target.numpy()))
        assert grasp_success(best, gts)
