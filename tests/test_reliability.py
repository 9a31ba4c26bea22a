"""The service as a LIVE uvicorn process on loopback (``python -m service``): schemathesis against the
committed OpenAPI document, a corpus of bad inputs (each answered with its documented 4xx, and a
good request still served after each), bounded load (no error, bounded memory growth), and faults
(missing or corrupt model, SIGTERM under load).

Short inside `make test`; `make reliability` (CFFGN_RELIABILITY=long) runs the load for 60 s and
schemathesis with more examples. Load figures go to tests/artifacts/reliability-load.json.
"""
from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import signal
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from bench.http_bench import load
from bench.scene import EXAMPLE_DEPTH, EXAMPLE_DIR, EXAMPLE_RGB
from bench.server import ServerProcess, resident_kib
from grasp.imageio import encode_image
from service.settings import REPO_ROOT
from tests.test_reliability_support import artifacts_dir, png_bytes, service_model

LONG = os.environ.get("CFFGN_RELIABILITY") == "long"
LOAD_SECONDS = 60.0 if LONG else 10.0
WARMUP_SECONDS = 10.0 if LONG else 3.0
SCHEMATHESIS_EXAMPLES = 300 if LONG else 25
BODY_LIMIT = 1024 * 1024  # small, so that the oversized body is cheap to send
OPENAPI = REPO_ROOT / "openapi" / "openapi.json"

GOOD_RGB = (EXAMPLE_DIR / EXAMPLE_RGB).read_bytes()
GOOD_DEPTH = (EXAMPLE_DIR / EXAMPLE_DEPTH).read_bytes()
HEIGHT, WIDTH = cv2.imdecode(np.frombuffer(GOOD_RGB, np.uint8), cv2.IMREAD_UNCHANGED).shape[:2]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    return service_model(tmp_path_factory)


@pytest.fixture(scope="module")
def server(model, tmp_path_factory):
    log = tmp_path_factory.mktemp("reliability-server") / "server.log"
    env = {"CFFGN_THREADS": "1", "CFFGN_WORKERS": "2", "CFFGN_MAX_BODY_BYTES": str(BODY_LIMIT)}
    with ServerProcess(model.path, log, env=env) as running:
        yield running
        assert running.process.poll() is None, f"the server died:\n{running.output()[-2000:]}"


def post_good(url: str, path: str = "/grasp") -> httpx.Response:
    files = {"rgb": ("rgb.png", GOOD_RGB), "depth": ("depth.png", GOOD_DEPTH)}
    return httpx.post(url + path, files=files, params={"maps": "none", "top_k": 3}, timeout=60)


def assert_good(url: str) -> None:
    response = post_good(url)
    assert response.status_code == 200, response.text
    body = response.json()
    assert isinstance(body["grasps"], list) and body["timing_ms"]["total"] > 0


# ----------------------------------------------------------------- schemathesis
def test_schemathesis_finds_no_server_error_and_no_spec_mismatch(server, tmp_path):
    cli = Path(sys.executable).parent / "schemathesis"
    assert cli.is_file(), "schemathesis is pinned in requirements/dev.txt: run `make install`"
    command = [str(cli), "run", str(OPENAPI), "--url", server.url, "--max-examples", str(SCHEMATHESIS_EXAMPLES),
               "--seed", "6", "--workers", "1", "--no-color", "--generation-database", "none",
               "--request-timeout", "30",
               "--checks", "not_a_server_error,status_code_conformance,content_type_conformance,"
                           "response_headers_conformance,response_schema_conformance"]
    result = subprocess.run(command, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-6000:]
    generated = [line for line in output.splitlines() if " generated" in line]
    assert generated and " 0 passed" not in generated[-1], output[-3000:]
    print(generated[-1].strip())
    assert_good(server.url)


# ----------------------------------------------------------------- the corpus of bad inputs
def _npy(array: np.ndarray) -> bytes:
    stream = io.BytesIO()
    np.save(stream, array)
    return stream.getvalue()


def _png_declaring(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width`` x ``height`` 8-bit RGB, with a few bytes of pixel data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\x00" * 64))
            + chunk(b"IEND", b""))


def _random_bytes(n: int) -> bytes:
    data = np.random.default_rng(6).integers(0, 256, n, dtype=np.uint8).tobytes()
    return b"\x00" + data[1:]  # no accidental magic number


def _json_body(rgb: str, depth: str, **fields) -> bytes:
    return json.dumps({"rgb": rgb, "depth": depth, **fields}).encode()


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


GREY = np.full((HEIGHT, WIDTH), 120, np.uint8)
COLOUR = np.full((HEIGHT, WIDTH, 3), 120, np.uint8)
DEPTH_MM = np.full((HEIGHT, WIDTH), 800, np.uint16)

# name -> (request keyword arguments for httpx.request("POST", ...), expected status, expected error code)
MULTIPART = "files"
CORPUS = {
    "random bytes as rgb": ({MULTIPART: {"rgb": _random_bytes(4096), "depth": GOOD_DEPTH}}, 415, "unsupported_format"),
    "random bytes as depth": ({MULTIPART: {"rgb": GOOD_RGB, "depth": _random_bytes(4096)}}, 415, "unsupported_format"),
    "empty rgb file": ({MULTIPART: {"rgb": b"", "depth": GOOD_DEPTH}}, 400, "empty_file"),
    "truncated rgb PNG": ({MULTIPART: {"rgb": GOOD_RGB[:len(GOOD_RGB) // 2], "depth": GOOD_DEPTH}}, 400,
                          "truncated_image"),
    "truncated depth PNG": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH[:-40]}}, 400, "truncated_image"),
    "PNG declaring 100000 x 100000": ({MULTIPART: {"rgb": _png_declaring(100_000, 100_000), "depth": GOOD_DEPTH}},
                                      413, "too_many_pixels"),
    "PNG declaring 0 x 10": ({MULTIPART: {"rgb": _png_declaring(0, 10), "depth": GOOD_DEPTH}}, 400,
                             "undecodable_image"),
    "rgb and depth of different sizes": ({MULTIPART: {"rgb": GOOD_RGB, "depth": png_bytes(DEPTH_MM[:120, :160])}},
                                         422, "size_mismatch"),
    "all-NaN depth (.npy)": ({MULTIPART: {"rgb": GOOD_RGB, "depth": _npy(np.full((HEIGHT, WIDTH), np.nan, np.float32))}},
                             422, "no_valid_depth"),
    "all-inf depth (float TIFF)": ({MULTIPART: {"rgb": GOOD_RGB,
                                                "depth": encode_image(np.full((HEIGHT, WIDTH), np.inf, np.float32), ".tiff")}},
                                   422, "no_valid_depth"),
    "all-zero depth (16-bit PNG)": ({MULTIPART: {"rgb": GOOD_RGB, "depth": png_bytes(np.zeros_like(DEPTH_MM))}},
                                    422, "no_valid_depth"),
    "grey rgb": ({MULTIPART: {"rgb": png_bytes(GREY), "depth": GOOD_DEPTH}}, 422, "wrong_channels"),
    "RGBA rgb": ({MULTIPART: {"rgb": png_bytes(np.dstack([COLOUR, GREY])), "depth": GOOD_DEPTH}}, 422,
                 "wrong_channels"),
    "16-bit rgb": ({MULTIPART: {"rgb": png_bytes(COLOUR.astype(np.uint16) * 256), "depth": GOOD_DEPTH}}, 422,
                   "wrong_bit_depth"),
    "8-bit depth PNG": ({MULTIPART: {"rgb": GOOD_RGB, "depth": png_bytes(GREY)}}, 422, "wrong_bit_depth"),
    "JPEG depth": ({MULTIPART: {"rgb": GOOD_RGB, "depth": encode_image(GREY, ".jpg")}}, 415, "unsupported_format"),
    "missing depth part": ({MULTIPART: {"rgb": GOOD_RGB}}, 400, "missing_part"),
    "oversized body": ({MULTIPART: {"rgb": GOOD_RGB, "depth": _random_bytes(BODY_LIMIT + 1)}}, 413, "body_too_large"),
    "text/plain body": ({"content": b"hello", "headers": {"content-type": "text/plain"}}, 415, "unsupported_media_type"),
    "malformed JSON": ({"content": b'{"rgb": "AAAA", ', "headers": {"content-type": "application/json"}}, 400,
                       "invalid_json"),
    "JSON that is not an object": ({"content": b"[1, 2]", "headers": {"content-type": "application/json"}}, 400,
                                   "invalid_json"),
    "malformed base64": ({"content": _json_body("not base64 !!", _b64(GOOD_DEPTH)),
                          "headers": {"content-type": "application/json"}}, 400, "invalid_base64"),
    "JSON top_k out of range": ({"content": _json_body(_b64(GOOD_RGB), _b64(GOOD_DEPTH), top_k=500),
                                 "headers": {"content-type": "application/json"}}, 422, "invalid_parameter"),
    "top_k=0": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"top_k": 0}}, 422, "invalid_parameter"),
    "size not a multiple of 32": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"size": 100}}, 422,
                                  "invalid_parameter"),
    "size=4096": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"size": 4096}}, 422,
                  "invalid_parameter"),
    "depth_scale=0": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"depth_scale": 0}}, 422,
                      "invalid_parameter"),
    "depth_scale=nan": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"depth_scale": "nan"}}, 422,
                        "invalid_parameter"),
    "maps=png": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"maps": "png"}}, 422,
                 "invalid_parameter"),
    "roi outside the image": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH},
                               "params": {"roi": f"{WIDTH - 10},0,64,64"}}, 422, "invalid_roi"),
    "roi not four numbers": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"roi": "1,2,3"}}, 422,
                             "invalid_parameter"),
    "fx without fy, cx, cy": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"fx": 600}}, 422,
                              "invalid_parameter"),
    "camera_to_base not rigid": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH},
                                  "params": {"fx": 600, "fy": 600, "cx": 160, "cy": 120,
                                             "camera_to_base": ",".join(["2"] * 16)}}, 422, "invalid_parameter"),
    "unknown parameter": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH}, "params": {"colour": "red"}}, 422,
                          "invalid_parameter"),
}


def _send(url: str, path: str, request: dict) -> httpx.Response:
    request = dict(request)
    if MULTIPART in request:
        request[MULTIPART] = {name: (f"{name}.bin", data) for name, data in request[MULTIPART].items()}
    return httpx.request("POST", url + path, timeout=60, **request)


@pytest.mark.parametrize("path", ["/grasp", "/grasp/overlay"])
@pytest.mark.parametrize("case", list(CORPUS))
def test_bad_input_gets_its_documented_4xx_and_the_server_goes_on(server, case, path):
    request, status, code = CORPUS[case]
    response = _send(server.url, path, request)
    assert response.status_code == status, (case, response.status_code, response.text[:300])
    assert response.headers["content-type"].startswith("application/json")
    body = response.json()
    assert body["error"] == code, (case, body)
    assert isinstance(body["detail"], str) and len(body["detail"]) > 10, body
    assert_good(server.url)


def test_one_pixel_images_are_served_with_grasps_inside_the_pixel(server):
    # Not refused: the 1 x 1 ROI is resized to the network size; what comes back still lies in that pixel.
    files = {"rgb": ("rgb.png", png_bytes(np.full((1, 1, 3), 120, np.uint8))),
             "depth": ("depth.png", png_bytes(np.full((1, 1), 800, np.uint16)))}
    response = httpx.post(server.url + "/grasp", files=files, params={"top_k": 5}, timeout=60)
    assert response.status_code == 200, response.text
    for grasp in response.json()["grasps"]:
        assert -0.5 <= grasp["x"] <= 0.5 and -0.5 <= grasp["y"] <= 0.5, grasp
    assert_good(server.url)


def test_overlay_is_a_png_of_the_image(server):
    response = post_good(server.url, "/grasp/overlay")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "image/png"
    image = cv2.imdecode(np.frombuffer(response.content, np.uint8), cv2.IMREAD_UNCHANGED)
    assert image.shape == (HEIGHT, WIDTH, 3)
    original = cv2.imdecode(np.frombuffer(GOOD_RGB, np.uint8), cv2.IMREAD_UNCHANGED)
    changed = np.any(image != original, axis=2)
    grasps = post_good(server.url).json()["grasps"]
    assert changed.any() == bool(grasps)
    # Drawn only near the grasps (their rectangles, plus room for the line width and the rank label).
    near = np.zeros_like(changed)
    for grasp in grasps:
        corners = np.array(grasp["corners"])
        x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 4
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 4
        near[max(0, y0 - 12):max(0, y1), max(0, x0):max(0, x1 + 50)] = True
    assert not (changed & ~near).any()


# ----------------------------------------------------------------- bounded load
def test_bounded_load_has_no_error_and_bounded_memory(server):
    params = {"maps": "none"}
    url = server.url + "/grasp"
    warm = asyncio.run(load(url, GOOD_RGB, GOOD_DEPTH, params, 16, WARMUP_SECONDS, "warm-up"))
    before = resident_kib(server.pid)
    result = asyncio.run(load(url, GOOD_RGB, GOOD_DEPTH, params, 16, LOAD_SECONDS, "load"))
    after = resident_kib(server.pid)
    summary = {"seconds": round(result["seconds"], 1), "concurrency": 16, "requests": result["requests"],
               "errors": result["errors"], "failures": result["failures"], "per_s": round(result["per_s"], 1),
               "latency_ms": {k: round(v, 1) for k, v in result.get("latency", {}).items() if k != "n"},
               "rss_mib_after_warmup": round(before / 1024, 1), "rss_mib_after_load": round(after / 1024, 1),
               "warmup_requests": warm["requests"]}
    (artifacts_dir() / "reliability-load.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary))
    assert warm["errors"] == 0 and result["errors"] == 0, result["failures"]
    assert result["requests"] >= 16
    assert after < before * 1.10, f"resident memory grew from {before} KiB to {after} KiB under load"
    assert_good(server.url)


# ----------------------------------------------------------------- faults
def _start_fails(model_path: Path, log: Path) -> str:
    server = ServerProcess(model_path, log)
    process = server.start()
    try:
        returncode = process.wait(timeout=60)
    except subprocess.TimeoutExpired:
        server.stop()
        pytest.fail(f"the server started with {model_path}:\n{server.output()[-2000:]}")
    assert returncode == 2, server.output()[-2000:]
    return server.output()


def test_a_missing_model_stops_the_start_with_a_clear_message(tmp_path):
    missing = tmp_path / "nowhere.onnx"
    output = _start_fails(missing, tmp_path / "server.log")
    assert f"error: model file not found: {missing}" in output
    assert "Traceback" not in output


def test_a_corrupt_model_stops_the_start_with_a_clear_message(tmp_path):
    corrupt = tmp_path / "corrupt.onnx"
    corrupt.write_bytes(_random_bytes(20_000))
    output = _start_fails(corrupt, tmp_path / "server.log")
    assert f"error: cannot load the model {corrupt}:" in output and "Failed to load model" in output, output[-2000:]
    assert "Traceback" not in output


def test_sigterm_under_load_lets_the_requests_in_flight_finish(model, tmp_path):
    env = {"CFFGN_THREADS": "1", "CFFGN_WORKERS": "2"}
    with ServerProcess(model.path, tmp_path / "server.log", env=env) as server:
        # Heavy requests (the whole image at network size 1024, with maps) so that most are still being
        # served or queued behind the 2 workers when the signal comes.
        params = {"size": 1024, "roi": f"0,0,{WIDTH},{HEIGHT}"}
        files = {"rgb": ("rgb.png", GOOD_RGB), "depth": ("depth.png", GOOD_DEPTH)}
        signalled = {}

        async def one(client):
            try:
                response = await client.post(server.url + "/grasp", files=files, params=params)
            except httpx.HTTPError as error:
                response = error
            return response, time.monotonic()

        async def burst():
            async with httpx.AsyncClient(timeout=120) as client:
                tasks = [asyncio.create_task(one(client)) for _ in range(8)]
                await asyncio.sleep(0.3)  # all sent and being served (or queued) on loopback
                signalled["at"] = time.monotonic()
                server.process.send_signal(signal.SIGTERM)
                return await asyncio.gather(*tasks)

        started = time.monotonic()
        results = asyncio.run(burst())
        returncode = server.process.wait(timeout=60)
        elapsed = time.monotonic() - started
        after_signal = sum(finished > signalled["at"] for _, finished in results)
        assert after_signal >= 1, "every request had finished before SIGTERM: nothing was in flight"
        for response, _ in results:
            assert isinstance(response, httpx.Response), f"a request in flight failed: {response!r}"
            assert response.status_code == 200, response.text[:300]
            body = response.json()  # complete JSON: no half response
            assert len(body["maps"]["q"]) > 0 and body["timing_ms"]["total"] > 0
        # uvicorn shuts down gracefully, then re-raises the signal: exit status 0 or "killed by SIGTERM".
        assert returncode in (0, -signal.SIGTERM), server.output()[-2000:]
        assert "Finished server process" in server.output(), server.output()[-2000:]
        with pytest.raises(httpx.TransportError):
            httpx.get(server.url + "/health", timeout=5)
        print(f"{after_signal} of 8 requests still in flight at SIGTERM, all answered; exit after {elapsed:.1f} s")
