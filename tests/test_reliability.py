"""The service as a LIVE Granian process on loopback (``python -m service``): schemathesis against the
committed OpenAPI document, a corpus of bad and hostile inputs (each answered with its documented 4xx
within 2 s, and a good request still served after each), bounded load (no error, bounded memory
growth), peak memory at the defaults under the Kubernetes limit, connection abuse (idle, half-sent
headers and bodies closed, connections past the cap kept waiting, admission refusals), headers and
metrics labels, and faults (missing or corrupt model, SIGTERM under load or with a body that never
ends).

Short inside `make test`; `make reliability` (CFFGN_RELIABILITY=long) runs the load for 60 s and
schemathesis with more examples. Load figures go to tests/artifacts/reliability-load.json.
"""
from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import re
import resource
import signal
import socket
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

from bench.connections import open_sockets
from bench.http_bench import load
from bench.scene import EXAMPLE_DEPTH, EXAMPLE_DIR, EXAMPLE_RGB, raw_parts
from bench.server import ServerProcess, cpu_and_faults, resident_kib
from grasp.imageio import encode_image
from service.__main__ import READ_BUFFER_BYTES, SHUTDOWN_MESSAGE, raise_open_file_limit
from service.settings import Settings
from tests.support.paths import REPO_ROOT
from tests.support.reliability import (artifacts_dir, jpeg_file, png_bytes, png_file, repeated_scans,
                                       service_model, tiff_declaring, tiff_with_a_second_size)
from tests.support.service import metric_value

LONG = os.environ.get("CFFGN_RELIABILITY") == "long"
LOAD_SECONDS = 60.0 if LONG else 10.0
WARMUP_SECONDS = 10.0 if LONG else 3.0
SCHEMATHESIS_EXAMPLES = 300 if LONG else 25
BODY_LIMIT = 1024 * 1024  # small, so that the oversized body is cheap to send
ANSWER_SECONDS = 2.0  # the most any bad or hostile request may take to be answered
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
    # Room for the 16 clients of the load test (admission itself is tested on the strict server).
    env = {"CFFGN_THREADS": "1", "CFFGN_WORKERS": "2", "CFFGN_QUEUE": "14", "CFFGN_MAX_BODY_BYTES": str(BODY_LIMIT)}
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
    "millimetres as float depth (.npy)": ({MULTIPART: {"rgb": GOOD_RGB, "depth": _npy(DEPTH_MM.astype(np.float32))}},
                                          422, "implausible_depth"),
    # One valid pixel, which the whole image's resize to 32 x 32 (nearest neighbour) skips.
    "depth whose only valid pixel the resize skips": (
        {MULTIPART: {"rgb": GOOD_RGB, "depth": png_bytes(np.pad(np.full((1, 1), 800, np.uint16), ((1, HEIGHT - 2), (1, WIDTH - 2))))},
         "params": {"roi": f"0,0,{WIDTH},{HEIGHT}", "size": 32}}, 422, "no_valid_depth"),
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
    # The hardening review's hostile inputs.
    "TIFF with a second ImageWidth/ImageLength": ({MULTIPART: {"rgb": GOOD_RGB, "depth": tiff_with_a_second_size()}},
                                                  400, "undecodable_image"),
    "TIFF declaring 4096 x 4096 x 4 float64": ({MULTIPART: {"rgb": GOOD_RGB, "depth": tiff_declaring(
        4096, 4096, np.zeros((4, 4, 4), np.float64))}}, 422, "wrong_channels"),
    "progressive JPEG with 300 scans": ({MULTIPART: {"rgb": repeated_scans(jpeg_file(40, 30, progressive=True),
                                                                           300), "depth": GOOD_DEPTH}},
                                        422, "too_many_scans"),
    "truncated JPEG": ({MULTIPART: {"rgb": jpeg_file(WIDTH, HEIGHT)[:3000], "depth": GOOD_DEPTH}}, 400,
                       "truncated_image"),
    "truncated JPEG with its end marker": ({MULTIPART: {"rgb": jpeg_file(WIDTH, HEIGHT)[:3000] + b"\xff\xd9",
                                                        "depth": GOOD_DEPTH}}, 400, "truncated_image"),
    "truncated progressive JPEG with its end marker": ({MULTIPART: {
        "rgb": jpeg_file(WIDTH, HEIGHT, progressive=True)[:3000] + b"\xff\xd9", "depth": GOOD_DEPTH}}, 400,
        "truncated_image"),
    "PNG 2,000,000 pixels wide": ({MULTIPART: {"rgb": png_file(2_000_000, 1), "depth": GOOD_DEPTH}}, 413,
                                  "too_many_pixels"),
    "JSON integer of 5000 digits": ({"content": b'{"rgb": "", "depth": "", "top_k": ' + b"7" * 5000 + b"}",
                                     "headers": {"content-type": "application/json"}}, 400, "invalid_json"),
    "roi holding 10**400": ({"content": _json_body(_b64(GOOD_RGB), _b64(GOOD_DEPTH), roi=[10**400, 0, 8, 8]),
                             "headers": {"content-type": "application/json"}}, 422, "invalid_parameter"),
    "fx=fy=1e-310": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH},
                      "params": {"fx": "1e-310", "fy": "1e-310", "cx": 160, "cy": 120}}, 422, "invalid_parameter"),
    "four turns beyond the memory budget": ({MULTIPART: {"rgb": GOOD_RGB, "depth": GOOD_DEPTH},
                                             "params": {"rotations": 4, "size": 2048}}, 422, "rotations_too_large"),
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
    start = time.monotonic()
    response = _send(server.url, path, request)
    elapsed = time.monotonic() - start
    assert response.status_code == status, (case, response.status_code, response.text[:300])
    assert elapsed < ANSWER_SECONDS, f"{case}: answered after {elapsed:.1f} s"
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


def _raw_frame(width: int, height: int) -> tuple[bytes, bytes, dict]:
    """Raw rgb8 + 16UC1 frames of a box on a table, and their query parameters."""
    rgb = np.random.default_rng(3).integers(0, 256, (height, width, 3), dtype=np.uint8)
    depth = np.full((height, width), 0.8, np.float32)
    depth[height // 3:2 * height // 3, width // 3:2 * width // 3] = 0.75
    return raw_parts(rgb, depth)


def test_steady_requests_reuse_memory_and_a_large_one_gives_it_back(model, tmp_path):
    """Frames of one size, one after another, fault in few fresh pages (a fixed 1 MB mmap threshold
    cost about 1550 page faults a 640 x 480 raw frame; now 1-2 measured alone, 121 once inside the
    whole suite on a busier machine); after a 2048 x 2048 frame the process is back within the
    slack of its warm footprint, plus the request's own 21 MB body."""
    slack_mib = 32
    env = {"CFFGN_THREADS": "1", "CFFGN_MEMORY_SLACK_MIB": str(slack_mib)}
    with ServerProcess(model.path, tmp_path / "server.log", env=env) as server, httpx.Client(timeout=120) as client:
        def post(frame, **params) -> None:
            rgb, depth, query = frame
            response = client.post(server.url + "/grasp", files={"rgb": ("rgb", rgb), "depth": ("depth", depth)},
                                   params={**query, "maps": "none", "rotations": 1, **params})
            assert response.status_code == 200, response.text

        warm = resident_kib(server.pid) / 1024
        small = _raw_frame(640, 480)
        for _ in range(5):
            post(small, roi="centre")
        _, before = cpu_and_faults(server.pid)
        for _ in range(20):
            post(small, roi="centre")
        faults = (cpu_and_faults(server.pid)[1] - before) / 20
        large = _raw_frame(2048, 2048)
        post(large, roi="0,0,2048,2048", size=1024)
        after_large = resident_kib(server.pid) / 1024
        metrics = client.get(server.url + "/metrics").text
    trims = metric_value(metrics, "cffgn_memory_trims_total")
    body_mib = (len(large[0]) + len(large[1])) / (1 << 20)
    print(json.dumps({"faults_per_request": faults, "warm_mib": round(warm), "after_large_mib": round(after_large)}))
    assert faults < 500, f"{faults:.0f} page faults a request"
    assert after_large < warm + slack_mib + body_mib + 16, (warm, after_large)
    assert trims >= 1  # and /metrics says so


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
    # The 8 requests all admitted, and time for them on a busy machine (the bound is tested below).
    env = {"CFFGN_THREADS": "1", "CFFGN_WORKERS": "2", "CFFGN_QUEUE": "6", "CFFGN_SHUTDOWN_TIMEOUT": "60"}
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
        assert returncode == 0, server.output()[-2000:]
        assert SHUTDOWN_MESSAGE in server.output(), server.output()[-2000:]
        with pytest.raises(httpx.TransportError):
            httpx.get(server.url + "/health", timeout=5)
        print(f"{after_signal} of 8 requests still in flight at SIGTERM, all answered; exit after {elapsed:.1f} s")


# ----------------------------------------------------------------- headers, routes, metrics labels
def test_answers_carry_the_security_headers_and_health_answers_head(server):
    for response in (httpx.get(server.url + "/health"), httpx.head(server.url + "/health"),
                     httpx.get(server.url + "/nowhere"), post_good(server.url)):
        assert response.headers["x-content-type-options"] == "nosniff", response.headers
        assert response.headers["x-frame-options"] == "DENY"
        assert response.headers["server"] == "cffgn"  # the service, not the HTTP server and its version
    head = httpx.head(server.url + "/health")
    assert head.status_code == 200 and head.content == b""


def test_static_does_not_redirect_to_the_clients_host_and_docs_need_no_cdn(server):
    response = httpx.get(server.url + "/static", headers={"host": "attacker.example"})
    assert response.status_code == 404 and "location" not in response.headers
    assert response.json()["error"] == "not_found"
    assert httpx.get(server.url + "/docs").status_code == 404  # Swagger UI would load from a CDN
    assert httpx.get(server.url + "/openapi.json").json()["info"]["title"]
    page = httpx.get(server.url + "/").text
    assert "http://" not in page and "https://" not in page  # the page loads nothing from elsewhere


def test_metrics_labels_stay_bounded_and_grasps_are_counted(server):
    def metrics() -> str:
        return httpx.get(server.url + "/metrics").text

    def grasps_total(text: str) -> float:
        return metric_value(text, "cffgn_grasps_total")

    before = metrics()
    with httpx.Client() as client:
        for index in range(300):
            client.request(f"MADEUP{index}", server.url + f"/made-up-{index}")
    after = metrics()
    assert len(after) - len(before) < 2000, f"/metrics grew from {len(before)} to {len(after)} bytes"
    assert 'method="other"' in after and "MADEUP" not in after
    returned = len(post_good(server.url).json()["grasps"])
    assert returned > 0 and grasps_total(metrics()) - grasps_total(after) == returned


# ----------------------------------------------------------------- connection abuse
CONNECTION_TIMEOUT = 1.0  # keep-alive and body read timeouts of the strict server, seconds


@pytest.fixture(scope="module")
def strict_server(model, tmp_path_factory):
    """One worker, no queue and short timeouts: the limits show in a second or two."""
    log = tmp_path_factory.mktemp("strict-server") / "server.log"
    env = {"CFFGN_THREADS": "1", "CFFGN_WORKERS": "1", "CFFGN_QUEUE": "0",
           "CFFGN_KEEP_ALIVE_TIMEOUT": str(CONNECTION_TIMEOUT), "CFFGN_READ_TIMEOUT": str(CONNECTION_TIMEOUT)}
    with ServerProcess(model.path, log, env=env) as running:
        yield running
        assert running.process.poll() is None, f"the server died:\n{running.output()[-2000:]}"


def _connect(server: ServerProcess, sent: bytes = b"") -> socket.socket:
    connection = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    connection.sendall(sent)
    return connection


def _read_until_closed(connection: socket.socket) -> tuple[bytes, float]:
    """Everything the server sends before it closes the connection, and when it closed it."""
    start, received = time.monotonic(), b""
    while chunk := connection.recv(65536):
        received += chunk
    connection.close()
    return received, time.monotonic() - start


HALF_HEADERS = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Slow: "
HALF_BODY = (b"POST /grasp HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 5000\r\n\r\n"
             b'{"rgb": "')


ONE_REQUEST = b"GET /health HTTP/1.1\r\nHost: x\r\n\r\n"


@pytest.mark.parametrize("sent", [b"", ONE_REQUEST, HALF_HEADERS, HALF_BODY],
                         ids=["idle", "idle after a request", "half-sent headers", "half-sent body"])
def test_idle_and_half_sent_connections_are_closed(strict_server, sent):
    connection = _connect(strict_server, sent)
    received, closed_after = _read_until_closed(connection)
    assert closed_after < CONNECTION_TIMEOUT + 2, f"closed after {closed_after:.1f} s"
    print(f"closed after {closed_after:.2f} s, having sent {len(sent)} bytes")
    if sent == HALF_BODY:  # a request the app had started on is answered, with the usual JSON error
        assert received.startswith(b"HTTP/1.1 408") and b'"request_timeout"' in received, received[:300]
    elif sent == ONE_REQUEST:  # answered, then closed as idle (keep-alive)
        assert received.startswith(b"HTTP/1.1 200") and received.count(b"HTTP/1.1") == 1, received[:300]
    else:
        assert received == b"", received[:300]
    assert httpx.get(strict_server.url + "/health", timeout=5).status_code == 200


def test_many_idle_connections_do_not_stop_health_and_are_all_closed(strict_server):
    idle = [_connect(strict_server) for _ in range(300)]
    assert httpx.get(strict_server.url + "/health", timeout=5).status_code == 200
    closed = [_read_until_closed(connection)[1] for connection in idle]
    assert max(closed) < CONNECTION_TIMEOUT + 3, f"the last idle connection closed after {max(closed):.1f} s"


def test_idle_connections_beyond_a_low_inherited_file_limit_do_not_stop_health(model, tmp_path):
    # Started with a soft limit of 256 open files (containers often give 1024): the server raises
    # it to the hard limit, so 600 idle connections still leave /health answering.
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and hard < 2000:
        pytest.skip(f"the hard limit of open files here is {hard}")
    resource.setrlimit(resource.RLIMIT_NOFILE, (256, hard))
    try:
        server = ServerProcess(model.path, tmp_path / "server.log", env={"CFFGN_KEEP_ALIVE_TIMEOUT": "30"})
        server.start()
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    try:
        server.wait_ready()
        limits = Path(f"/proc/{server.pid}/limits").read_text()
        assert re.search(r"Max open files\s+(\d+)", limits).group(1) == str(hard if hard != resource.RLIM_INFINITY
                                                                           else 1 << 20)
        idle = [_connect(server) for _ in range(600)]
        try:
            time.sleep(0.5)  # every connection accepted by now
            assert httpx.get(server.url + "/health", timeout=5).status_code == 200
        finally:
            for connection in idle:
                connection.close()
    finally:
        server.stop()


def test_connections_beyond_the_cap_wait_and_hold_no_descriptor(model, tmp_path):
    cap = 8
    env = {"CFFGN_THREADS": "1", "CFFGN_MAX_CONNECTIONS": str(cap), "CFFGN_KEEP_ALIVE_TIMEOUT": "30"}
    with ServerProcess(model.path, tmp_path / "server.log", env=env) as server:
        time.sleep(0.3)  # the readiness probe's connection closed
        at_rest = open_sockets(server.pid)
        held = [_connect(server) for _ in range(cap)]
        waiting = [_connect(server, ONE_REQUEST) for _ in range(100)]
        try:
            time.sleep(1.0)
            assert open_sockets(server.pid) <= at_rest + cap  # the 100 are the kernel's, not the server's
            waiting[0].settimeout(0.5)
            with pytest.raises(TimeoutError):  # not served while the cap's connections are open
                waiting[0].recv(1)
            for connection in held:
                connection.close()
            for connection in waiting:
                connection.settimeout(10)
                assert connection.recv(65536).startswith(b"HTTP/1.1 200"), "a waiting request went unanswered"
                connection.close()
        finally:
            for connection in held + waiting:
                connection.close()


def test_requests_beyond_the_admission_capacity_get_503_with_retry_after(strict_server):
    # The strict server admits one request at a time: a body that stalls holds the only place.
    holder = _connect(strict_server, HALF_BODY)
    time.sleep(0.2)
    response = post_good(strict_server.url)
    assert response.status_code == 503, response.text
    assert response.json()["error"] == "busy" and int(response.headers["retry-after"]) >= 1
    # The Open Inference Protocol's infer holds a body and a worker too: the same admission.
    tensor = {"inputs": [{"name": "rgbd", "shape": [1, 4, 32, 32], "datatype": "FP32", "data": [0.0] * 4096}]}
    infer = httpx.post(strict_server.url + "/v2/models/cffgn/infer", json=tensor, timeout=10)
    assert infer.status_code == 503 and infer.json()["error"] == "busy", infer.text
    _read_until_closed(holder)  # 408 once the stalled body times out: the place is free again
    assert_good(strict_server.url)


def test_sigterm_exits_in_time_while_a_body_never_ends(model, tmp_path):
    # The default shutdown timeout: the target is for the defaults.
    with ServerProcess(model.path, tmp_path / "server.log", env={"CFFGN_THREADS": "1"}) as server:
        chunked = (b"POST /grasp HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                   b"Transfer-Encoding: chunked\r\n\r\n")
        connection = _connect(server, chunked)
        signalled = time.monotonic()
        server.process.send_signal(signal.SIGTERM)
        while server.process.poll() is None and time.monotonic() - signalled < 15:
            try:
                connection.sendall(b"1\r\n \r\n")  # a byte every 0.2 s: never stalled, never finished
            except OSError:
                break
            time.sleep(0.2)
        returncode = server.process.wait(timeout=20)
        exited_after = time.monotonic() - signalled
        connection.close()
        assert exited_after < 10, f"exited {exited_after:.1f} s after SIGTERM"
        assert returncode == 0 and SHUTDOWN_MESSAGE in server.output(), server.output()[-2000:]
        assert "Traceback" not in server.output(), server.output()[-2000:]  # the dropped request is no error
        print(f"exit {exited_after:.1f} s after SIGTERM with a body that never ends")


# ----------------------------------------------------------------- memory at the defaults
def _kubernetes_memory_limit_mib() -> float:
    import yaml

    deployment = yaml.safe_load((REPO_ROOT / "docker" / "k8s" / "deployment.yaml").read_text())
    (container,) = deployment["spec"]["template"]["spec"]["containers"]
    limit = container["resources"]["limits"]["memory"]
    units = {"Mi": 1, "Gi": 1024}
    return float(limit[:-2]) * units[limit[-2:]]


def _peak_resident_mib(pid: int) -> float:
    status = dict(line.split(":", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines())
    return int(status["VmHWM"].split()[0]) / 1024


def _hold_unfinished_headers(server: ServerProcess, count: int) -> list[socket.socket]:
    """``count`` connections, each with request headers just under the read buffer and never ended."""
    head = b"GET /health HTTP/1.1\r\nHost: x\r\nX-Never-Ends: " + b"a" * (READ_BUFFER_BYTES - 8 * 1024)
    held = []
    for _ in range(count):
        held.append(_connect(server))
        held[-1].sendall(head)
    return held


def test_peak_memory_at_the_defaults_stays_under_the_kubernetes_limit(model, tmp_path):
    """The heaviest input inside the limits, on every worker and every queue place at once: images of
    the pixel limit (4096 x 4096) at the largest network size, and JSON bodies near the body limit,
    while the connection cap's worth of connections each fill their read buffer with headers."""
    connections = Settings.model_fields["max_connections"].default
    side = 4096
    rows, columns = np.mgrid[0:side, 0:side]
    colour = np.dstack([columns % 256, rows % 256, (rows + columns) % 256]).astype(np.uint8)
    heavy = {"rgb": ("rgb.jpg", cv2.imencode(".jpg", colour)[1].tobytes()),
             "depth": ("depth.png", png_bytes((800 + (columns // 64) % 20).astype(np.uint16)))}
    params = {"size": 2048, "roi": f"0,0,{side},{side}", "maps": "none"}
    noise = np.random.default_rng(6).integers(0, 256, (2400, 3200, 3), dtype=np.uint8)
    near_limit = json.dumps({"rgb": _b64(cv2.imencode(".png", noise)[1].tobytes()), "depth": _b64(GOOD_DEPTH)})
    # The defaults (2 workers, 4 queued, the cap) but a keep-alive timeout that lets the held headers
    # last through the burst.
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    held_count = min(connections, raise_open_file_limit() - 256)  # this process needs a descriptor for each too
    try:
        with ServerProcess(model.path, tmp_path / "server.log", env={"CFFGN_KEEP_ALIVE_TIMEOUT": "60"}) as server:
            assert 24e6 < len(near_limit) < 32 * 1024 * 1024
            held = _hold_unfinished_headers(server, held_count)

            async def burst():
                async with httpx.AsyncClient(timeout=300) as client:
                    work = [client.post(server.url + "/grasp", files=heavy, params=params) for _ in range(2)]
                    work += [client.post(server.url + "/grasp", content=near_limit,
                                         headers={"content-type": "application/json"}) for _ in range(4)]
                    return await asyncio.gather(*work)

            try:
                statuses = [r.status_code for r in asyncio.run(burst())]
                peak = _peak_resident_mib(server.pid)
            finally:
                for connection in held:
                    connection.close()
            time.sleep(0.5)  # the held connections' buffers freed
            settled = resident_kib(server.pid) / 1024
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    limit = _kubernetes_memory_limit_mib()
    figures = {"peak_rss_mib": round(peak), "rss_after_mib": round(settled), "kubernetes_limit_mib": limit,
               "held_header_connections": held_count, "statuses": statuses}
    (artifacts_dir() / "reliability-memory.json").write_text(json.dumps(figures, indent=1) + "\n")
    print(json.dumps(figures))
    # The JSON bodies' rgb and depth differ in size: 422 size_mismatch after decoding, as intended.
    assert statuses == [200, 200, 422, 422, 422, 422], statuses
    assert peak < limit, f"peak resident memory {peak:.0f} MiB is over the Kubernetes limit of {limit:.0f} MiB"
