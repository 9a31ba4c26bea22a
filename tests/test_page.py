"""The page at GET / in a real headless Chromium (Debian's chromium + chromedriver, driven over
the W3C WebDriver HTTP protocol with httpx): pick the bundled example or upload two files, wait for
the drawing, check the table, the overlay and the heat maps against the API, save a screenshot
under tests/artifacts/. Skips, saying why, where chromium or chromedriver is not installed
(`make browser` installs them)."""
from __future__ import annotations

import base64
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import numpy as np
import pytest

from bench.scene import EXAMPLE_DEPTH, EXAMPLE_DIR, EXAMPLE_RGB
from bench.server import ServerProcess, free_port
from tests.test_reliability_support import artifacts_dir, service_model

CHROMIUM = Path("/usr/bin/chromium")
ELEMENT = "element-6066-11e4-a52e-4f735466cecf"  # the W3C key of an element reference
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--disable-dev-shm-usage", "--window-size=1400,1100"]


class WebDriver:
    """The few W3C WebDriver commands the test needs, over HTTP."""

    def __init__(self, url: str, chromium: Path, profile: Path):
        self.http = httpx.Client(base_url=url, timeout=60)
        options = {"binary": str(chromium), "args": [*CHROMIUM_FLAGS, f"--user-data-dir={profile}"]}
        answer = self._call("POST", "/session", {"capabilities": {"alwaysMatch": {
            "browserName": "chrome", "goog:chromeOptions": options}}})
        self.session = answer["sessionId"]

    def _call(self, method: str, path: str, body: dict | None = None):
        response = self.http.request(method, path, json=body)
        value = response.json()["value"]
        if response.status_code != 200:
            raise AssertionError(f"WebDriver {method} {path}: {value.get('error')}: {value.get('message', '')[:500]}")
        return value

    def command(self, method: str, path: str, body: dict | None = None):
        return self._call(method, f"/session/{self.session}{path}", body)

    def open(self, url: str) -> None:
        self.command("POST", "/url", {"url": url})

    def find(self, css: str) -> str:
        return self.command("POST", "/element", {"using": "css selector", "value": css})[ELEMENT]

    def click(self, css: str) -> None:
        self.command("POST", f"/element/{self.find(css)}/click", {})

    def type_file(self, css: str, path: Path) -> None:
        self.command("POST", f"/element/{self.find(css)}/value", {"text": str(path)})

    def script(self, source: str, *args):
        return self.command("POST", "/execute/sync", {"script": source, "args": list(args)})

    def wait_for(self, source: str, timeout: float = 60.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.script(source)
            if value:
                return value
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for: {source}")

    def screenshot(self, path: Path) -> None:
        path.write_bytes(base64.b64decode(self.command("GET", "/screenshot")))

    def quit(self) -> None:
        try:
            self.command("DELETE", "")
        finally:
            self.http.close()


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
    port = free_port()
    log = tmp_path_factory.mktemp("chromedriver") / "chromedriver.log"
    with log.open("wb") as out:
        process = subprocess.Popen([driver_binary, f"--port={port}"], stdout=out, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 20
    while True:
        try:
            if httpx.get(url + "/status", timeout=2).json()["value"]["ready"]:
                break
        except (httpx.TransportError, ValueError, KeyError):
            pass
        if time.monotonic() > deadline or process.poll() is not None:
            process.kill()
            pytest.fail(f"chromedriver did not start: {log.read_text(errors='replace')[-1000:]}")
        time.sleep(0.1)
    driver = WebDriver(url, CHROMIUM, tmp_path_factory.mktemp("chromium-profile"))
    yield driver
    driver.quit()
    process.terminate()
    process.wait(10)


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
    posts = [url.split("?")[0].removeprefix(server_url) for url in state["resources"] if "/grasp" in url]
    assert posts == ["/grasp"], f"one inference a view, got {posts}"
    outside = [url for url in state["resources"] if not url.startswith(server_url)]
    assert not outside, f"the page fetched from outside the service: {outside}"


def test_the_bundled_example_is_detected_and_drawn(server, browser):
    browser.open(server.url + "/")
    assert browser.script("return document.title") == "CFFGN grasp detection"
    browser.click("#example")
    assert browser.wait_for(RESULT_STATE) == "done", browser.script("return document.getElementById('status').textContent")
    state = browser.script(PAGE_STATE)
    browser.screenshot(artifacts_dir() / "page-example.png")
    rgb, depth = (EXAMPLE_DIR / EXAMPLE_RGB).read_bytes(), (EXAMPLE_DIR / EXAMPLE_DEPTH).read_bytes()
    _check_page(state, _api_grasps(server, rgb, depth, top_k=5), server.url, 320, 240)


def test_uploaded_files_are_detected_and_a_bad_upload_says_why(server, browser, tmp_path):
    browser.open(server.url + "/")
    rgb_path, depth_path = tmp_path / "rgb.png", tmp_path / "depth.png"
    rgb_path.write_bytes((EXAMPLE_DIR / EXAMPLE_RGB).read_bytes())
    depth_path.write_bytes((EXAMPLE_DIR / EXAMPLE_DEPTH).read_bytes())
    browser.type_file("#rgb-file", rgb_path)
    browser.type_file("#depth-file", depth_path)
    browser.script("document.getElementById('top-k').value = '3'")
    browser.click("#run")
    assert browser.wait_for(RESULT_STATE) == "done"
    state = browser.script(PAGE_STATE)
    browser.screenshot(artifacts_dir() / "page-upload.png")
    _check_page(state, _api_grasps(server, rgb_path.read_bytes(), depth_path.read_bytes(), top_k=3), server.url, 320, 240)

    # The depth image as the colour image: the service's 422 message reaches the person.
    browser.open(server.url + "/")
    browser.type_file("#rgb-file", depth_path)
    browser.type_file("#depth-file", depth_path)
    browser.click("#run")
    assert browser.wait_for(RESULT_STATE) == "error"
    message = browser.script("return document.getElementById('status').textContent")
    assert "422 wrong_bit_depth" in message and "8-bit" in message, message
