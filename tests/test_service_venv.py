"""The service's dependency set is complete: a fresh virtual environment made from
requirements/service.txt plus pytest and httpx only (no torch, no onnx) runs the service tests.

This is what the Docker image installs, so it proves the image's requirements without a Docker
engine. `make service-venv-test` runs this file; pip's cache keeps it around a minute.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

from tests.support.paths import REPO_ROOT
from tests.support.service import TEST_MODEL_ENV, build_controlled_model

SERVICE_TESTS = ["tests/test_service.py", "tests/test_service_live.py", "tests/test_service_openapi.py"]
TEST_TOOLS = ("pytest", "httpx")


def _pinned_test_tools() -> list[str]:
    """pytest and httpx at the versions requirements/ pins (dev.txt includes them all)."""
    lines = [line for path in sorted((REPO_ROOT / "requirements").glob("*.txt")) for line in path.read_text().splitlines()]
    pins = [line.strip() for line in lines if re.match(rf"^({'|'.join(TEST_TOOLS)})==", line.strip())]
    assert len(pins) == len(TEST_TOOLS), f"requirements/ must pin {TEST_TOOLS} once each, found {pins}"
    return pins


@pytest.mark.slow
def test_service_tests_pass_in_a_venv_made_from_service_requirements_only(tmp_path):
    venv = tmp_path / "service-venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check",
         "-r", str(REPO_ROOT / "requirements" / "service.txt"), *_pinned_test_tools()],
        capture_output=True, text=True, timeout=600,
    )
    assert install.returncode == 0, install.stdout + install.stderr

    listed = subprocess.run([str(python), "-m", "pip", "list", "--format=freeze"], capture_output=True, text=True,
                            check=True).stdout.lower()
    assert "torch" not in listed and "\nonnx==" not in "\n" + listed  # onnxruntime, yes; onnx and torch, no

    # The controlled test model is built here (the dev environment has onnx) and handed over.
    model = build_controlled_model(tmp_path / "controlled.onnx")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env[TEST_MODEL_ENV] = str(model)
    run = subprocess.run(
        [str(python), "-m", "pytest", "-q", "-p", "no:cacheprovider", "-W", "ignore::DeprecationWarning",
         *SERVICE_TESTS],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=600,
    )
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-3000:]
    assert re.search(r"\d+ passed", run.stdout) and "failed" not in run.stdout.splitlines()[-1]
