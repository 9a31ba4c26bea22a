"""The page at GET / in a real headless Chromium (Debian's chromium + chromedriver, driven with
Selenium): pick the bundled example or upload two files, wait for the drawing, check the table, the
overlay and the heat maps against the API, save a screenshot under tests/artifacts/. Skips, saying
why, where chromium or chromedriver is not installed (`make browser` installs them)."""
from __future__ import annotations

import base64
import shutil
from pathlib import Path

import httpx
import numpy as np
import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

from bench.scene import EXAMPLE_DEPTH, EXAMPLE_DIR, EXAMPLE_RGB
from bench.server import ServerProcess
from tests.support.reliability import artifacts_dir, service_model

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1400,1100"]
RESULT_TIMEOUT_S = 60


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    model = service_model(tmp_path_factory)
    log = tmp_path_factory.mktemp("page-server") / "server.log"
    with ServerProcess(model.path, log, env={"CFFGN_THREADS": "1"}) as running:
        yield running


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    driver_binary = shutil.which("chromedriver")
    if not CHROMIUM.is_file() or driver_binary is None:
        pytest.skip("needs Debian's chromium and chromedriver (`make browser`: apt-get install -y chromium "
                    "chromium-driver); not installed here")
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in [*CHROMIUM_FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium-profile')}"]:
        options.add_argument(flag)
    log = tmp_path_factory.mktemp("chromedriver") / "chromedriver.log"
    # The driver is named, so Selenium never looks for (or downloads) one of its own.
    driver = webdriver.Chrome(options=options, service=Service(driver_binary, log_output=str(log)))
    driver.set_script_timeout(RESULT_TIMEOUT_S)
    yield driver
    driver.quit()


def _wait_for(driver, script: str):
    """The script's value once it is truthy (polled), or fail after RESULT_TIMEOUT_S."""
    return WebDriverWait(driver, RESULT_TIMEOUT_S, poll_frequency=0.1).until(
        lambda d: d.execute_script(script), message=f"timed out waiting for: {script}")


def _status(driver) -> str:
    return driver.find_element(By.ID, "status").text


RESULT_STATE = "const s = document.getElementById('status'); return ['done', 'error'].includes(s.className) && s.className;"
PAGE_STATE = """
const overlay = document.getElementById('overlay');
const drawn = overlay.getContext('2d').getImageData(0, 0, overlay.width, overlay.height).data;
let jawPixels = 0;  // the jaws' red (220, 40, 40), which the example image does not have
for (let i = 0; i < drawn.length; i += 4) jawPixels += drawn[i] > 180 && drawn[i + 1] < 90 && drawn[i + 2] < 90;
const q = document.getElementById('map-q');
const pixels = q.getContext('2d').getImageData(0, 0, q.width, q.height).data;
const distinct = new Set();
let opaque = 0;
for (let i = 0; i < pixels.length; i += 4) {
  distinct.add(pixels[i] * 65536 + pixels[i + 1] * 256 + pixels[i + 2]);
  opaque += pixels[i + 3] === 255;
}
return {
  status: document.getElementById('status').textContent,
  rows: [...document.querySelectorAll('#grasps tbody tr.grasp')].map(r => [...r.cells].map(c => c.textContent)),
  timings: [...document.querySelectorAll('#timings tbody tr')].map(r => r.cells[0].textContent),
  overlay: [overlay.width, overlay.height, jawPixels],
  qmap: [q.width, q.height, distinct.size, opaque],
  resources: performance.getEntriesByType('resource').map(e => e.name),
};
"""


def _api_grasps(server, rgb: bytes, depth: bytes, top_k: int) -> dict:
    files = {"rgb": ("rgb.png", rgb), "depth": ("depth.png", depth)}
    response = httpx.post(server.url + "/grasp", files=files, params={"top_k": top_k}, timeout=60)
    assert response.status_code == 200, response.text
    return response.json()


def _check_page(state: dict, expected: dict, server_url: str, width: int, height: int) -> None:
    assert state["overlay"][:2] == [width, height], state["overlay"]
    assert state["overlay"][2] > 20, "no grasp drawn on the overlay"
    grasps = expected["grasps"]
    assert len(grasps) >= 1, "the example should give at least one grasp"
    assert len(state["rows"]) == len(grasps)
    # The page shows the API's own numbers: same request, same model, deterministic.
    for row, grasp in zip(state["rows"], grasps):
        assert row[1:3] == [f"{grasp['x']:.1f}", f"{grasp['y']:.1f}"], (row, grasp)
        assert row[6] == f"{grasp['quality']:.3f}"
    rows, cols = expected["maps"]["shape"]
    assert state["qmap"][:2] == [cols, rows]
    assert state["qmap"][3] == rows * cols, "the Q heat map is not painted everywhere"
    q = np.frombuffer(base64.b64decode(expected["maps"]["q"]), "<f2").astype(np.float32)
    if q.max() - q.min() > 0.02:  # a trained model's Q varies; a fresh one's is nearly flat
        assert state["qmap"][2] > 10, "the Q heat map is one flat colour where Q varies"
    assert {"server total", "round trip /grasp"} <= set(state["timings"])
    assert ("turned 4 ways" in state["status"]) == (expected["rotations"] == 4), state["status"]
    posts = [url.split("?")[0].removeprefix(server_url) for url in state["resources"] if "/grasp" in url]
    assert posts == ["/grasp"], f"one inference a view, got {posts}"
    outside = [url for url in state["resources"] if not url.startswith(server_url)]
    assert not outside, f"the page fetched from outside the service: {outside}"


def test_the_bundled_example_is_detected_and_drawn(server, browser):
    browser.get(server.url + "/")
    assert browser.title == "CFFGN grasp detection"
    browser.find_element(By.ID, "example").click()
    assert _wait_for(browser, RESULT_STATE) == "done", _status(browser)
    state = browser.execute_script(PAGE_STATE)
    browser.save_screenshot(str(artifacts_dir() / "page-example.png"))
    rgb, depth = (EXAMPLE_DIR / EXAMPLE_RGB).read_bytes(), (EXAMPLE_DIR / EXAMPLE_DEPTH).read_bytes()
    _check_page(state, _api_grasps(server, rgb, depth, top_k=5), server.url, 320, 240)


def test_uploaded_files_are_detected_and_a_bad_upload_says_why(server, browser, tmp_path):
    browser.get(server.url + "/")
    rgb_path, depth_path = tmp_path / "rgb.png", tmp_path / "depth.png"
    rgb_path.write_bytes((EXAMPLE_DIR / EXAMPLE_RGB).read_bytes())
    depth_path.write_bytes((EXAMPLE_DIR / EXAMPLE_DEPTH).read_bytes())
    browser.find_element(By.ID, "rgb-file").send_keys(str(rgb_path))
    browser.find_element(By.ID, "depth-file").send_keys(str(depth_path))
    browser.execute_script("document.getElementById('top-k').value = '3'")
    browser.find_element(By.ID, "run").click()
    assert _wait_for(browser, RESULT_STATE) == "done", _status(browser)
    state = browser.execute_script(PAGE_STATE)
    browser.save_screenshot(str(artifacts_dir() / "page-upload.png"))
    _check_page(state, _api_grasps(server, rgb_path.read_bytes(), depth_path.read_bytes(), top_k=3), server.url, 320, 240)

    # The depth image as the colour image, on the same page: the service's 422 message reaches the
    # person, and the previous answer no longer shows as if it were this one's.
    browser.find_element(By.ID, "rgb-file").send_keys(str(depth_path))
    browser.find_element(By.ID, "depth-file").send_keys(str(depth_path))
    browser.find_element(By.ID, "run").click()
    assert _wait_for(browser, RESULT_STATE) == "error", _status(browser)
    message = browser.execute_script("return document.getElementById('status').textContent")
    assert "422 wrong_bit_depth" in message and "8-bit" in message, message
    assert browser.execute_script("return document.getElementById('result').hidden") is True
