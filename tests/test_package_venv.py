"""`pip install '.[ros]'` in a fresh virtual environment: the `cffgn` command works from the installed
package alone (its page and shipped model included, no torch), on real frames and on a ROS 2 bag.

The sources are copied to a temporary folder first (the build writes build/ and *.egg-info beside
them), without the training checkpoints or data; pip's cache keeps the install to about half a minute.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from tests.support.paths import REPO_ROOT

pytest.importorskip("rosbags", reason="rosbags is the [ros] extra (requirements/ros.txt)")
from rosbags.rosbag2.enums import StoragePlugin  # noqa: E402

from tests.support.rosbag import FRAMES, read_output, write_bag  # noqa: E402
from tests.support.rosbag import frames  # noqa: E402, F401 (the fixture)
from bench.server import free_port  # noqa: E402
from tests.support.live import wait_until_ready  # noqa: E402

PACKAGE_SOURCES = ["pyproject.toml", "README.md", "LICENSE", "requirements", "grasp", "service", "robot", "training",
                   "export"]
SHIPPED_MODEL = ["models/cffgn-synthetic.onnx", "models/cffgn-synthetic.json"]
TOPICS = ["--color", "/camera/color/image_raw", "--depth", "/camera/aligned_depth_to_color/image_raw",
          "--info", "/camera/color/camera_info"]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The bin folder of a fresh venv with the package and its [ros] extra installed."""
    root = tmp_path_factory.mktemp("package")
    source = root / "source"
    (source / "models").mkdir(parents=True)
    for name in PACKAGE_SOURCES:
        if (REPO_ROOT / name).is_dir():
            shutil.copytree(REPO_ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(REPO_ROOT / name, source / name)
    for name in SHIPPED_MODEL:
        shutil.copy2(REPO_ROOT / name, source / name)
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    install = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                              f"{source}[ros]"], capture_output=True, text=True, timeout=600)
    assert install.returncode == 0, install.stdout[-3000:] + install.stderr[-3000:]
    return venv / "bin"


def outside_the_checkout(installed: Path, *args, **kwargs) -> subprocess.CompletedProcess:
    """A command of the venv run where the checkout's packages cannot be imported."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "CFFGN_MODEL")}
    return subprocess.run([str(a) for a in args], cwd=installed.parent.parent, env={**env, "OMP_NUM_THREADS": "1"},
                          capture_output=True, text=True, timeout=300, **kwargs)


@pytest.mark.slow
def test_installed_cffgn_predicts_on_a_real_frame_as_the_checkout_does(installed, sample_data):
    assert outside_the_checkout(installed, installed / "python", "-c", "import torch").returncode != 0
    help_ = outside_the_checkout(installed, installed / "cffgn", "--help")
    assert help_.returncode == 0 and all(c in help_.stdout for c in ("serve", "predict", "bag"))

    frame = (sample_data / "realcam" / FRAMES[0]).resolve()  # the commands run in another folder
    args = ["predict", frame / "rgb.png", frame / "depth.tiff", "--camera-info", frame / "meta.json", "--top-k", "3",
            "--json"]
    from_package = outside_the_checkout(installed, installed / "cffgn", *args)
    assert from_package.returncode == 0, from_package.stderr
    from_checkout = subprocess.run([sys.executable, "-m", "robot.cli", *map(str, args)], cwd=REPO_ROOT, capture_output=True,
                                   text=True, timeout=300)
    assert from_checkout.returncode == 0, from_checkout.stderr
    package_json, checkout_json = json.loads(from_package.stdout), json.loads(from_checkout.stdout)
    assert package_json["grasps"] and package_json["grasps"][0]["camera"]
    assert package_json["grasps"] == checkout_json["grasps"]
    assert package_json["model"] == checkout_json["model"]  # the shipped model, from the package's own copy


@pytest.mark.slow
def test_installed_cffgn_bag_writes_the_grasps_of_a_bag(installed, frames, tmp_path):  # noqa: F811
    write_bag(tmp_path / "in", frames[:2], StoragePlugin.MCAP)
    run = outside_the_checkout(installed, installed / "cffgn", "bag", tmp_path / "in", tmp_path / "out", *TOPICS,
                               "--top-k", "2")
    assert run.returncode == 0, run.stderr
    written = read_output(tmp_path / "out")
    assert [len(p.poses) > 0 for p in written["/cffgn/grasps"]] == [True, True]
    assert len(written["/cffgn/markers"]) == 2


@pytest.mark.slow
def test_installed_cffgn_serve_has_its_page_and_model(installed):
    port = free_port()
    process = subprocess.Popen([str(installed / "cffgn"), "serve", "--port", str(port)], cwd=installed.parent.parent,
                               env={k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "CFFGN_MODEL")},
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until_ready(port, process, "cffgn serve")
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as reply:
            assert reply.status == 200 and b"<html" in reply.read().lower()
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/model", timeout=5) as reply:
            assert json.loads(reply.read())["name"] == "cffgn-synthetic"
    finally:
        process.terminate()
        process.communicate(timeout=20)
