"""bench.realcam on a few real frames and the Cornell dev images (only where $CFFGN_SAMPLE_DATA is set).

The bounds are loose versions of what the shipped model measured (docs/depth-checks.md): with the
checks on, 4 of these 6 frames have a sound top grasp over the whole frame, none with them off; with
roi=auto 5 and 2, and both Primesense frames' top grasps on the object's mask (whole frame: 1 and
0; posted as they are, the centred square: 2 and 2), all in one pass. Cornell dev top-1 in one
pass: 39 / 49 with the checks on and off, on the labels' window; 34 posted as they are.
"""
from __future__ import annotations

import cv2
import pytest

from bench.realcam import (CORNELL_WINDOWS, SAMPLE_ENV, UNCALIBRATED, VIEWS, frame_options, main, read_frames, run_cornell, run_realcam,
                           wilson_interval)
from grasp.checks import Gripper
from service.pipeline import predict_checked
from service.runner import GraspRunner
from service.settings import DEFAULT_MODEL

FRAMES = ("gqcnn-single_object-primesense-0", "gqcnn-single_object-primesense-1", "ucn-000000", "ucn-000001",
          "ucn-000002", "ucn-000003")


def test_wilson_interval_matches_the_textbook_values():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    low, high = wilson_interval(5, 19)
    assert (round(low, 3), round(high, 3)) == (0.118, 0.488)
    assert wilson_interval(19, 19)[1] == pytest.approx(1.0) and wilson_interval(0, 19)[0] == 0.0
    assert wilson_interval(19, 19)[0] == pytest.approx(0.832, abs=1e-3)


def test_the_judge_says_what_made_a_grasp_unsound():
    # An 8 cm tall, 5 cm wide box on a table 0.8 m away, its mask given: across it the grasp is sound;
    # on the bare table it is off the mask; too wide for the gripper it fails the opening; none at all.
    import numpy as np
    from bench.realcam import Frame, judge
    from grasp.camera import Intrinsics
    from grasp.rectangle import Grasp

    depth = np.full((240, 320), 0.8, np.float32)
    mask = np.zeros(depth.shape, bool)
    mask[100:140, 140:180] = True
    depth[mask] = 0.72
    frame = Frame("box", np.zeros((*depth.shape, 3), np.uint8), depth, Intrinsics(600.0, 600.0, 160.0, 120.0), mask)
    across = judge(Grasp(160, 120, 0.0, 70.0, 10.0, 0.9), frame, Gripper())  # 70 px at 0.72 m: 84 mm
    assert across.sound and across.failed == () and across.why() == "sound"
    off = judge(Grasp(60, 200, 0.0, 40.0, 10.0, 0.9), frame, Gripper())
    assert not off.sound and "on the mask" in off.failed and off.why().startswith("not sound (on the mask")
    wide = judge(Grasp(160, 120, 0.0, 150.0, 10.0, 0.9), frame, Gripper())  # 150 px at 0.72 m: 0.18 m
    assert not wide.sound and "opening" in wide.failed and "on the mask" not in wide.failed
    assert judge(None, frame, Gripper()).failed == ("no grasp",)
    # The table tilted by 40 degrees from the optical axis: an opening along the tilt that is 8 cm
    # facing the camera is 8 / cos(40) = 10.4 cm on the table, which the table approach holds to the gripper.
    rows = np.mgrid[:240, :320][0]
    tilted = (0.8 / ((rows - 120.0) / 600.0 * np.sin(np.radians(40)) + np.cos(np.radians(40)))).astype(np.float32)
    tilted[mask] -= 0.06
    frame = Frame("tilted box", frame.rgb, tilted, frame.intrinsics, mask)
    along = Grasp(160, 120, np.pi / 2, 0.08 * 600.0 / float(tilted[120, 160]), 10.0, 0.9)
    assert judge(along, frame, Gripper()).sound
    assert judge(along, frame, Gripper(), "table").failed == ("opening",)


def test_the_data_comes_from_the_arguments_or_the_sample_variable(monkeypatch, tmp_path, capsys):
    monkeypatch.delenv(SAMPLE_ENV, raising=False)
    with pytest.raises(SystemExit) as stopped:
        main([])
    assert stopped.value.code == 2 and f"set ${SAMPLE_ENV}" in capsys.readouterr().err
    monkeypatch.setenv(SAMPLE_ENV, str(tmp_path))  # a folder without realcam/ in it
    with pytest.raises(SystemExit) as stopped:
        main([])
    assert stopped.value.code == 2 and f"--root {tmp_path / 'realcam'} is not a folder" in capsys.readouterr().err


@pytest.fixture(scope="module")
def runner():
    if not DEFAULT_MODEL.is_file():
        pytest.skip("the shipped model is not there")
    loaded = GraspRunner(DEFAULT_MODEL, threads=1)
    loaded.warm_up()
    return loaded


def test_checks_make_more_top_grasps_sound_on_real_frames(sample_data, runner):
    frames = [f for f in read_frames(sample_data / "realcam") if f.name in FRAMES]
    assert len(frames) == len(FRAMES)
    results, passing = run_realcam(runner, frames, Gripper())
    sound = {key: sum(verdict.sound for _, verdict, _ in rows) for key, rows in results.items()}
    assert sound["whole frame", True] >= 3 and sound["whole frame", True] > sound["whole frame", False], sound
    assert sound["whole frame, size=auto", True] >= 2, sound
    # Cropped to the objects, both Primesense frames' top grasps land on the object's mask.
    assert sound["roi=auto", True] >= sound["whole frame", True], sound
    assert sound["roi=auto", False] >= 2 and sound["roi=auto", False] > sound["whole frame", False], sound
    primesense = [v for _, v, _ in results["roi=auto", False] if v.by_mask]
    assert len(primesense) == 2 and all(v.on_object for v in primesense), primesense
    # In the centred square, the single objects near the middle are found too.
    posted = [v for _, v, _ in results["centred square", True] if v.by_mask]
    assert len(posted) == 2 and all(v.on_object for v in posted), posted
    # Posted without the intrinsics (roi=peak, the checks in pixels) as well.
    uncalibrated = [v for _, v, _ in results[UNCALIBRATED, True] if v.by_mask]
    assert len(uncalibrated) == 2 and all(v.on_object for v in uncalibrated), uncalibrated
    # Where the judge's tests are the checks' own (frames without a mask), a sound top grasp with the
    # checks on is one that passed them: a frame with no passing candidate has none. (On a masked
    # frame the judge goes by the mask, so a grasp on the object that fails, say, in_image is sound.)
    # The judge leaves out in_image, which is about the ROI rather than the scene: where an ROI ends
    # inside the frame, a top grasp whose finger reaches past it may be sound with no candidate passing.
    for view in VIEWS:
        for frame, (_, verdict, _), count in zip(frames, results[view, True], passing[view]):
            if count == 0 and verdict.sound and not verdict.by_mask:
                result = predict_checked(runner, frame.rgb, frame.depth, frame_options(frame, view, True), Gripper())
                failed = {name for name, ok in result.grasps[0][1].as_dict().items() if ok is False}
                assert failed == {"in_image"}, (view, frame.name, failed)


def test_the_contact_sheet_is_written_only_when_asked(sample_data, tmp_path, monkeypatch, capsys):
    root = tmp_path / "frames"
    root.mkdir()
    for name in FRAMES[:2]:
        (root / name).symlink_to(sample_data / "realcam" / name)
    monkeypatch.chdir(tmp_path)  # the sheet's old default path was relative: nothing may appear here
    assert main(["--root", str(root), "--cornell", ""]) == 0
    out = capsys.readouterr().out
    assert not (tmp_path / "bench").exists() and "contact sheet" not in out
    assert "Not sound with roi=auto, size=auto and the checks on:" in out
    sheet = tmp_path / "out" / "sheet.png"
    assert main(["--root", str(root), "--cornell", "", "--sheet", str(sheet)]) == 0
    image = cv2.imread(str(sheet))
    assert image is not None and image.shape[0] > 0 and f"contact sheet: {sheet}" in capsys.readouterr().out


def test_checks_keep_the_cornell_top1_accuracy(sample_data, runner):
    results = run_cornell(runner, sample_data / "cornell-dev" / "01", Gripper())
    assert set(results) == {(window, checks) for window in CORNELL_WINDOWS for checks in (False, True)}
    assert all(len(hits) == 49 for hits in results.values())
    labelled, posted = CORNELL_WINDOWS
    assert sum(results[labelled, True]) >= 27 and sum(results[labelled, True]) >= sum(results[labelled, False]) - 2
    # The default (roi=peak) knows nothing of where the labels are: it scores no more than their window.
    assert 20 <= sum(results[posted, True]) <= sum(results[labelled, True]), results


def test_the_support_of_a_small_table_over_the_floor_is_its_top(sample_data):
    """ucn-000005 shows a coffee table with the carpet all round it, which covers as many pixels as
    the table top: the support must be the top the objects stand on, not the carpet."""
    from grasp.checks import fit_support
    from grasp.imageio import read_depth

    path = sample_data / "realcam" / "ucn-000005" / "depth.tiff"
    if not path.is_file():
        pytest.skip(f"{path} is not there")
    depth = read_depth(path)
    plane = fit_support(depth)
    for x, y in [(150, 200), (300, 300), (450, 380)]:   # bare table top
        assert abs(plane.height(x, y, depth[y, x])) < 0.01
    for x, y in [(50, 450), (600, 50)]:                 # the carpet beside and beyond the table
        assert plane.height(x, y, depth[y, x]) < -0.3
