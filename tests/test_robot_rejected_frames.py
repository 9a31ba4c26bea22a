"""A frame the pipeline rejects (no valid depth in the ROI) is the service's 422 for the robot code too:
`Detector` raises that ServiceError, `cffgn predict` exits 1 with its code and a folder run goes on."""
from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient

from robot import cli
from robot.detect import Detector
from service.app import create_app
from service.errors import ServiceError
from service.settings import Settings
from tests.support.service import disc_scene, npy, png

CAMERA = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}


@pytest.fixture(scope="module")
def scene():
    rgb, depth = disc_scene(centre=(330, 250))
    return rgb, depth, np.zeros_like(depth)  # the last: no valid pixel anywhere


@pytest.fixture(scope="module")
def served_errors(scene):
    """What POST /grasp answers for the all-zero depth, without and with the camera (whose default
    ROI differs, and the detail names the ROI)."""
    rgb, _, no_depth = scene
    answers = {}
    with TestClient(create_app(Settings(threads=1))) as http:
        for camera in (False, True):
            answer = http.post("/grasp", params=CAMERA if camera else {}, files={"rgb": png(rgb), "depth": npy(no_depth)})
            assert answer.status_code == 422, answer.text
            answers[camera] = answer.json()
    assert answers[False] != answers[True]
    return answers


def test_detector_raises_the_services_422_for_a_frame_without_valid_depth(scene, served_errors):
    rgb, depth, no_depth = scene
    detector = Detector(settings=Settings(threads=1))
    assert detector.detect(rgb, depth, CAMERA).grasps  # the same scene with its depth is fine
    for camera, call in ((True, lambda: detector.detect(rgb, no_depth, CAMERA)),
                         (False, lambda: detector.detect_files(png(rgb), npy(no_depth)))):
        with pytest.raises(ServiceError) as raised:
            call()
        assert (raised.value.status, raised.value.code) == (422, "no_valid_depth")
        assert {"error": raised.value.code, "detail": raised.value.detail} == served_errors[camera]


def test_predict_exits_1_with_the_error_code_for_a_rejected_pair(scene, served_errors, tmp_path, capsys):
    rgb, _, no_depth = scene
    (tmp_path / "rgb.png").write_bytes(png(rgb))
    (tmp_path / "depth.npy").write_bytes(npy(no_depth))
    code = cli.main(["predict", str(tmp_path / "rgb.png"), str(tmp_path / "depth.npy")])
    out, err = capsys.readouterr()
    assert code == 1 and out == ""
    assert err == f"error: no_valid_depth: {served_errors[False]['detail']}\n"


def test_a_folder_run_reports_the_rejected_pair_and_goes_on(scene, served_errors, tmp_path, capsys):
    rgb, depth, no_depth = scene
    for name, frame_depth in (("0001-", no_depth), ("0002-", depth)):
        (tmp_path / f"{name}rgb.png").write_bytes(png(rgb))
        (tmp_path / f"{name}depth.npy").write_bytes(npy(frame_depth))
    code = cli.main(["predict", str(tmp_path), "--json", "--fx", "600", "--fy", "600", "--cx", "320", "--cy", "240"])
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert code == 1  # a frame was rejected
    assert [line["rgb"] for line in lines] == [str(tmp_path / "0001-rgb.png"), str(tmp_path / "0002-rgb.png")]
    assert {"error": lines[0]["error"], "detail": lines[0]["detail"]} == served_errors[True]
    assert "result" not in lines[0] and lines[1]["result"]["grasps"]
