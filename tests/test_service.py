"""The grasp service through its HTTP layer: every accepted format, the mapping back through ROI
and scaling, every client error, the operational routes, the API key and the settings.

Torch-free and onnx-free when $CFFGN_TEST_MODEL is given, so `make service-venv-test` runs this
file in an environment made from requirements/service.txt alone.
"""
from __future__ import annotations

import base64
import json
import math
import resource
import struct
import time
import zlib

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.__main__ import RESERVED_FILES, connection_cap
from service.app import create_app
from service.runner import GraspRunner
from service.settings import Settings
from tests.support.service import (MODEL_ANGLE, MODEL_WIDTH, controlled_model_path, decode_map, depth_png,
                                        depth_tiff, disc_scene, jpeg, metric_value, npy, png)

CENTRE = (400, 260)          # the disc's centre in the 640 x 480 scene
ROI = "300,180,200,150"       # around it, not centred, not square
SIZE = 320                    # longer side 200 -> 320: scale 1.6, maps 240 x 320 (padded to 256 x 320)


@pytest.fixture(scope="session")
def model_path(tmp_path_factory):
    return controlled_model_path(tmp_path_factory.mktemp("service-model"))


@pytest.fixture(scope="session")
def runner(model_path):
    loaded = GraspRunner(model_path, threads=1)
    loaded.warm_up()
    return loaded


@pytest.fixture(scope="module")
def client(model_path, runner):
    app = create_app(Settings(model_path=model_path, max_body_bytes=4 * 1024 * 1024, max_pixels=1024 * 1024),
                     runner=runner)
    with TestClient(app) as test_client:
        yield test_client


@pytest.fixture(scope="module")
def scene():
    return disc_scene(centre=CENTRE)


def post_files(client, rgb: bytes, depth: bytes, **params):
    return client.post("/grasp", params=params, files={"rgb": ("rgb", rgb), "depth": ("depth", depth)})


def assert_error(response, status: int, code: str):
    assert response.status_code == status, response.text
    body = response.json()
    assert body["error"] == code, body
    assert isinstance(body["detail"], str) and body["detail"]


# ----------------------------------------------------------------- accepted formats
def _encodings(rgb, depth):
    return {
        "png+png16": (png(rgb), depth_png(depth), {}),
        "jpeg+tiff": (jpeg(rgb), depth_tiff(depth), {}),
        "png+npy-float32": (png(rgb), npy(depth.astype(np.float32)), {}),
        "png+npy-uint16-scaled": (png(rgb), npy(np.round(depth / 0.0005).astype(np.uint16)), {"depth_scale": 0.0005}),
        "jpeg+png16-scaled": (jpeg(rgb), depth_png(depth, scale=0.0001), {"depth_scale": 0.0001}),
    }


@pytest.mark.parametrize("encoding", list(_encodings(*disc_scene(centre=CENTRE))))
def test_every_accepted_format_through_multipart(client, scene, encoding):
    rgb_bytes, depth_bytes, params = _encodings(*scene)[encoding]
    response = post_files(client, rgb_bytes, depth_bytes, roi=ROI, size=SIZE, **params)
    assert response.status_code == 200, response.text
    best = response.json()["grasps"][0]
    assert math.hypot(best["x"] - CENTRE[0], best["y"] - CENTRE[1]) < 2.0


def test_json_body_with_base64_images(client, scene):
    rgb, depth = scene
    body = {"rgb": base64.b64encode(png(rgb)).decode(), "depth": base64.b64encode(depth_tiff(depth)).decode(),
            "roi": [300, 180, 200, 150], "size": SIZE, "top_k": 2, "maps": "none"}
    response = client.post("/grasp", json=body)
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["maps"] is None
    assert math.hypot(result["grasps"][0]["x"] - CENTRE[0], result["grasps"][0]["y"] - CENTRE[1]) < 2.0


def test_json_body_completes_and_overrides_the_query_string(client, scene):
    rgb, depth = scene
    images = {"rgb": base64.b64encode(png(rgb)).decode(), "depth": base64.b64encode(depth_tiff(depth)).decode()}
    intrinsics = {"fx": 600.0, "fy": 600.0, "cx": 320.0, "cy": 240.0}
    # Rules between parameters apply to the merged request: size=auto and a partial set of
    # intrinsics in the query are completed by the body's fields.
    for query, body in [("size=auto", intrinsics), ("fx=600", {k: v for k, v in intrinsics.items() if k != "fx"})]:
        response = client.post(f"/grasp?{query}&maps=none", json={**images, **body})
        assert response.status_code == 200, (query, response.text)
        assert response.json()["grasps"][0]["camera"] is not None
    response = client.post("/grasp?rotations=4&maps=none", json={**images, "rotations": 1})
    assert response.status_code == 200 and response.json()["rotations"] == 1, response.text
    # A roi string in the body follows the query's pattern: integers only.
    assert_error(client.post("/grasp", json={**images, "roi": "1e2,0,10,10"}), 422, "invalid_parameter")
    # JSON booleans are not numbers (pydantic would take true as 1); checks is the one flag.
    for field in ("top_k", "rotations", "size"):
        refused = client.post("/grasp", json={**images, field: True})
        assert_error(refused, 422, "invalid_parameter")
        assert field in refused.json()["detail"]
    assert client.post("/grasp", json={**images, "checks": False, "maps": "none"}).status_code == 200
    # A multipart request has only the query: the same rules refuse it there.
    assert_error(post_files(client, png(rgb), depth_png(depth), size="auto"), 422, "invalid_parameter")
    # ... and a parameter sent as a text field is refused, not silently left out.
    misplaced = client.post("/grasp", files={"rgb": ("rgb.png", png(rgb)), "depth": ("d.tiff", depth_tiff(depth))},
                            data={"top_k": "3"})
    assert_error(misplaced, 400, "misplaced_parameter")
    assert "top_k" in misplaced.json()["detail"]


def test_json_base64_may_be_wrapped_as_the_base64_command_writes_it(client, scene):
    rgb, depth = scene
    wrapped = base64.encodebytes(png(rgb)).decode()  # 76 columns a line
    assert "\n" in wrapped
    response = client.post("/grasp", json={"rgb": wrapped, "depth": base64.b64encode(depth_tiff(depth)).decode(),
                                           "maps": "none"})
    assert response.status_code == 200, response.text


# ----------------------------------------------------------------- the mapping back
@pytest.mark.parametrize("roi,size", [(ROI, SIZE), ("330,200,120,120", 96), ("250,100,300,280", 224), (None, 224)])
def test_grasp_comes_back_in_the_pixels_of_the_image_as_sent(client, scene, roi, size):
    rgb, depth = scene
    # rotations=1: the controlled model's constant angle is blind to orientation (the turns cancel it).
    params = {"size": size, "rotations": 1} | ({"roi": roi} if roi else {})
    if roi is None:  # the default ROI (no intrinsics: roi=peak) is the 224 x 224 square centred on the disc
        rgb, depth = disc_scene(centre=(330, 250))
    response = post_files(client, png(rgb), depth_png(depth), **params)
    assert response.status_code == 200, response.text
    result = response.json()
    centre = CENTRE if roi else (330, 250)
    box = [int(v) for v in roi.split(",")] if roi else [330 - 112, 250 - 112, 224, 224]
    scale = size / max(box[2], box[3])
    best = result["grasps"][0]
    assert abs(best["x"] - centre[0]) < 1.5 and abs(best["y"] - centre[1]) < 1.5, best
    assert best["angle"] == pytest.approx(MODEL_ANGLE, abs=1e-3)
    # The model's opening is 0.2 * 150 = 30 network pixels, i.e. 30 / scale pixels of the image.
    assert best["length"] == pytest.approx(MODEL_WIDTH * 150 / scale, rel=0.02)
    assert best["width"] == pytest.approx(best["length"] / 2, rel=0.02)
    corners = np.array(best["corners"])
    assert corners.shape == (4, 2)
    assert np.allclose(corners.mean(axis=0), [best["x"], best["y"]], atol=1e-6)
    opening = corners[1] - corners[0]
    assert np.linalg.norm(opening) == pytest.approx(best["length"], rel=1e-6)
    assert math.atan2(-opening[1], opening[0]) == pytest.approx(MODEL_ANGLE, abs=1e-3)
    # The maps cover the ROI at network resolution and decode with numpy alone.
    maps = result["maps"]
    assert maps["roi"] == box
    assert maps["shape"] == [round(box[3] * scale), round(box[2] * scale)]
    q = decode_map(maps, "q").astype(np.float64)
    rows, cols = np.nonzero(q > 0.5)  # the blob's centroid (its top is a float16 plateau)
    row, col = rows.mean(), cols.mean()
    sx, sy = maps["scale"]
    assert abs(box[0] + (col + 0.5) / sx - 0.5 - centre[0]) < 2.0
    assert abs(box[1] + (row + 0.5) / sy - 0.5 - centre[1]) < 2.0
    assert float(q.max()) == pytest.approx(best["quality"], abs=1e-3)
    assert np.allclose(decode_map(maps, "angle"), MODEL_ANGLE, atol=2e-3)
    assert np.allclose(decode_map(maps, "width"), best["length"], rtol=0.02)


@pytest.mark.parametrize("params, turns", [({}, 4), ({"roi": "0,0,640,480", "size": 640}, 1),
                                           ({"rotations": 1}, 1), ({"rotations": 4, "size": 320}, 4)])
def test_the_response_says_which_rotations_ran(client, scene, params, turns):
    rgb, depth = scene
    response = post_files(client, png(rgb), depth_png(depth), maps="none", **params)
    assert response.status_code == 200, response.text
    assert response.json()["rotations"] == turns


@pytest.mark.parametrize("roi,size", [("0,0,1,1", 64), ("10,0,3,480", 256), ("0,0,640,480", 32)])
def test_extreme_rois_and_sizes_are_served(client, scene, roi, size):
    response = post_files(client, png(scene[0]), depth_png(scene[1]), roi=roi, size=size)
    assert response.status_code == 200, response.text
    box = [int(v) for v in roi.split(",")]
    scale = size / max(box[2], box[3])
    assert response.json()["maps"]["shape"] == [max(1, round(box[3] * scale)), max(1, round(box[2] * scale))]


def test_top_k_and_empty_scene(client):
    rgb, depth = disc_scene(centre=(360, 220))
    cv2.circle(rgb, (450, 300), 14, (255, 255, 255), -1)
    result = post_files(client, png(rgb), depth_png(depth), roi="300,180,200,150", top_k=5, maps="none").json()
    found = sorted((round(g["x"]), round(g["y"])) for g in result["grasps"])
    assert len(found) == 2
    assert np.allclose(found, [(360, 220), (450, 300)], atol=2)
    qualities = [g["quality"] for g in result["grasps"]]
    assert qualities == sorted(qualities, reverse=True)
    empty = np.full((480, 640, 3), 30, np.uint8)
    result = post_files(client, png(empty), depth_png(depth)).json()
    assert result["grasps"] == []


def test_response_carries_timing_and_model(client, scene, runner):
    result = post_files(client, png(scene[0]), depth_png(scene[1]), roi=ROI).json()
    timing = result["timing_ms"]
    assert set(timing) == {"decode", "preprocess", "inference", "postprocess", "total"}
    assert all(v >= 0 for v in timing.values())
    assert timing["total"] >= timing["decode"] + timing["inference"]
    assert result["model"] == {"name": "controlled-test-model", "version": "0", "sha256": runner.info.sha256}


# ----------------------------------------------------------------- client errors
def _png_header_only(width: int, height: int) -> bytes:
    """A PNG that declares ``width`` x ``height`` and holds nothing else."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", 13) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk


def _jpeg_header_only(width: int, height: int) -> bytes:
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x11\x00\x02\x11\x00\x03\x11\x00"
    return b"\xff\xd8" + sof + b"\xff\xd9"


def _bad_requests(rgb, depth):
    good_rgb, good_depth = png(rgb), depth_png(depth)
    rgba = cv2.imencode(".png", np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]))[1].tobytes()
    grey = cv2.imencode(".png", rgb[:, :, 0])[1].tobytes()
    rgb16 = cv2.imencode(".png", rgb.astype(np.uint16) * 257)[1].tobytes()
    depth8 = cv2.imencode(".png", (depth * 100).astype(np.uint8))[1].tobytes()
    small_depth = depth_png(depth[:240, :320])
    gif = b"GIF89a" + bytes(100)
    return {
        "undecodable rgb": (b"\x89PNG\r\n\x1a\n" + b"\x00" * 64, good_depth, {}, 400, "undecodable_image"),
        "truncated png": (good_rgb[: len(good_rgb) // 2], good_depth, {}, 400, "truncated_image"),
        "truncated jpeg": (jpeg(rgb)[:2000], good_depth, {}, 400, "truncated_image"),
        "truncated depth png": (good_rgb, good_depth[:-30], {}, 400, "truncated_image"),
        "truncated npy": (good_rgb, npy(depth)[:5000], {}, 400, "truncated_image"),
        "empty rgb": (b"", good_depth, {}, 400, "empty_file"),
        "grey rgb": (grey, good_depth, {}, 422, "wrong_channels"),
        "rgba rgb": (rgba, good_depth, {}, 422, "wrong_channels"),
        "16-bit rgb": (rgb16, good_depth, {}, 422, "wrong_bit_depth"),
        "8-bit depth png": (good_rgb, depth8, {}, 422, "wrong_bit_depth"),
        "float64 npy depth": (good_rgb, npy(depth.astype(np.float64)), {}, 422, "wrong_bit_depth"),
        "3-D npy depth": (good_rgb, npy(np.dstack([depth, depth])), {}, 422, "wrong_channels"),
        "rgb as tiff": (depth_tiff(depth), good_depth, {}, 415, "unsupported_format"),
        "depth as jpeg": (good_rgb, jpeg(rgb), {}, 415, "unsupported_format"),
        "gif": (gif, good_depth, {}, 415, "unsupported_format"),
        "size mismatch": (good_rgb, small_depth, {}, 422, "size_mismatch"),
        "no valid depth": (good_rgb, depth_png(np.zeros_like(depth)), {}, 422, "no_valid_depth"),
        "nan depth": (good_rgb, depth_tiff(np.full_like(depth, np.nan)), {}, 422, "no_valid_depth"),
        "float depth in millimetres": (good_rgb, npy(depth * 1000), {}, 422, "implausible_depth"),
        "millimetre png with depth_scale 1": (good_rgb, good_depth, {"depth_scale": 1}, 422, "implausible_depth"),
        "millimetre png with depth_scale 1e-6": (good_rgb, good_depth, {"depth_scale": 1e-6}, 422,
                                                 "implausible_depth"),
        "png over the pixel limit": (_png_header_only(100_000, 100_000), good_depth, {}, 413, "too_many_pixels"),
        "jpeg over the pixel limit": (_jpeg_header_only(60_000, 60_000), good_depth, {}, 413, "too_many_pixels"),
        "depth over the pixel limit": (good_rgb, _png_header_only(5000, 5000), {}, 413, "too_many_pixels"),
        "size not a multiple of 32": (good_rgb, good_depth, {"size": 100}, 422, "invalid_parameter"),
        "size too big": (good_rgb, good_depth, {"size": 4096}, 422, "invalid_parameter"),
        "top_k 0": (good_rgb, good_depth, {"top_k": 0}, 422, "invalid_parameter"),
        "top_k 51": (good_rgb, good_depth, {"top_k": 51}, 422, "invalid_parameter"),
        "roi outside": (good_rgb, good_depth, {"roi": "500,400,200,200"}, 422, "invalid_roi"),
        "roi malformed": (good_rgb, good_depth, {"roi": "1,2,3"}, 422, "invalid_parameter"),
        "roi empty": (good_rgb, good_depth, {"roi": "10,10,0,5"}, 422, "invalid_parameter"),
        "partial intrinsics": (good_rgb, good_depth, {"fx": 600, "fy": 600}, 422, "invalid_parameter"),
        "negative focal length": (good_rgb, good_depth, {"fx": -1, "fy": 600, "cx": 1, "cy": 1}, 422,
                                  "invalid_parameter"),
        "transform without intrinsics": (good_rgb, good_depth, {"camera_to_base": ",".join(["0"] * 16)}, 422,
                                         "invalid_parameter"),
        "transform not rigid": (good_rgb, good_depth, {"fx": 600, "fy": 600, "cx": 320, "cy": 240,
                                                       "camera_to_base": "2,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1"},
                                422, "invalid_parameter"),
        "transform of 15 numbers": (good_rgb, good_depth, {"fx": 600, "fy": 600, "cx": 320, "cy": 240,
                                                           "camera_to_base": ",".join(["1"] * 15)},
                                    422, "invalid_parameter"),
        "unknown maps encoding": (good_rgb, good_depth, {"maps": "png"}, 422, "invalid_parameter"),
        "zero depth scale": (good_rgb, good_depth, {"depth_scale": 0}, 422, "invalid_parameter"),
        "unknown parameter": (good_rgb, good_depth, {"tpo_k": 3}, 422, "invalid_parameter"),
    }


@pytest.mark.parametrize("case", list(_bad_requests(*disc_scene())))
def test_every_bad_upload_is_a_json_4xx(client, scene, case):
    rgb, depth, params, status, code = _bad_requests(*scene)[case]
    started = time.perf_counter()
    assert_error(post_files(client, rgb, depth, **params), status, code)
    assert time.perf_counter() - started < 2.0


def test_missing_parts_and_wrong_bodies(client, scene):
    good_rgb, good_depth = png(scene[0]), depth_png(scene[1])
    assert_error(client.post("/grasp", files={"rgb": ("rgb", good_rgb)}), 400, "missing_part")
    assert_error(client.post("/grasp", files={"depth": ("d", good_depth)}), 400, "missing_part")
    assert_error(client.post("/grasp", data={"rgb": "text", "depth": "text"}, files={"other": ("o", b"1")}),
                 400, "missing_part")
    assert_error(client.post("/grasp", content=b"--x\r\nbroken", headers={"content-type": "multipart/form-data"}),
                 400, "invalid_multipart")
    assert_error(client.post("/grasp", content=b"hello", headers={"content-type": "text/plain"}),
                 415, "unsupported_media_type")
    assert_error(client.post("/grasp"), 415, "unsupported_media_type")
    assert_error(client.post("/grasp", content=b"{not json", headers={"content-type": "application/json"}),
                 400, "invalid_json")
    assert_error(client.post("/grasp", json=[1, 2]), 400, "invalid_json")
    assert_error(client.post("/grasp", content=b"[" * 100_000, headers={"content-type": "application/json"}),
                 400, "invalid_json")
    assert_error(client.post("/grasp", json={"rgb": "AAAA"}), 400, "missing_part")
    assert_error(client.post("/grasp", json={"rgb": "not base64!", "depth": "AAAA"}), 400, "invalid_base64")
    body = {"rgb": base64.b64encode(good_rgb).decode(), "depth": base64.b64encode(good_depth).decode()}
    assert_error(client.post("/grasp", json=body | {"top_k": 99}), 422, "invalid_parameter")
    assert_error(client.post("/grasp", json=body | {"roi": [0, 0, 1000, 10]}), 422, "invalid_roi")
    assert_error(client.post("/grasp", json=body | {"size": "big"}), 422, "invalid_parameter")
    assert_error(client.get("/nowhere"), 404, "not_found")
    assert_error(client.get("/grasp"), 405, "method_not_allowed")


def test_body_over_the_limit_is_refused_before_it_is_read(client):
    limit = 4 * 1024 * 1024
    declared = client.post("/grasp", content=b"x" * (limit + 1), headers={"content-type": "application/json"})
    assert_error(declared, 413, "body_too_large")

    def stream():  # no Content-Length: chunked, counted as it arrives
        for _ in range(64):
            yield b"y" * (256 * 1024)

    streamed = client.post("/grasp", content=stream(), headers={"content-type": "application/json"})
    assert_error(streamed, 413, "body_too_large")


def test_body_limit_stops_reading_a_stream_once_over_the_limit(model_path, runner):
    app = create_app(Settings(model_path=model_path, max_body_bytes=10_000), runner=runner)
    chunks_read = 0
    messages = []

    async def receive():
        nonlocal chunks_read
        chunks_read += 1
        return {"type": "http.request", "body": b"y" * 1000, "more_body": chunks_read < 1000}

    async def send(message):
        messages.append(message)

    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
             "scheme": "http", "path": "/grasp", "raw_path": b"/grasp", "query_string": b"", "root_path": "",
             "headers": [(b"content-type", b"application/json"), (b"transfer-encoding", b"chunked")],
             "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80), "state": {}, "app": app}
    import anyio

    with TestClient(app):  # runs the lifespan (limiter, runner)
        anyio.run(app, scope, receive, send)
    assert chunks_read == 11  # 11 000 bytes: one chunk past the limit, not the 1 000 000 offered
    starts = [m for m in messages if m["type"] == "http.response.start"]
    assert [m["status"] for m in starts] == [413]
    body = b"".join(m.get("body", b"") for m in messages if m["type"] == "http.response.body")
    assert json.loads(body)["error"] == "body_too_large"


def test_api_key(model_path, runner, scene):
    app = create_app(Settings(model_path=model_path, api_key="s3cret"), runner=runner)
    with TestClient(app) as keyed:
        files = {"rgb": ("rgb", png(scene[0])), "depth": ("depth", depth_png(scene[1]))}
        assert_error(keyed.post("/grasp", files=files), 401, "unauthorized")
        assert_error(keyed.post("/grasp", files=files, headers={"X-API-Key": "wrong"}), 401, "unauthorized")
        assert_error(keyed.get("/model"), 401, "unauthorized")
        assert keyed.post("/grasp", files=files, headers={"X-API-Key": "s3cret"}).status_code == 200
        assert keyed.get("/health").status_code == 200  # probes need no key
        assert keyed.get("/ready").status_code == 200


# ----------------------------------------------------------------- operations
def test_health_ready_model(client, runner):
    assert client.get("/health").json() == {"status": "ok"}
    assert client.get("/ready").json() == {"ready": True, "model": "controlled-test-model"}
    model = client.get("/model").json()
    assert model["sha256"] == runner.info.sha256
    assert model["metadata"]["width_scale"] == "150.0"
    assert [o["name"] for o in model["outputs"]] == ["q", "cos2", "sin2", "width"]
    assert model["inputs"][0]["name"] == "rgbd"


def test_metrics_count_requests_by_route_and_status(model_path, runner, scene):
    app = create_app(Settings(model_path=model_path, max_body_bytes=2048), runner=runner)
    with TestClient(app) as fresh:
        fresh.get("/health")
        fresh.post("/grasp", content=b"z" * 4096, headers={"content-type": "application/json"})  # 413
        fresh.get("/no/such/path")
        text = fresh.get("/metrics").text
    assert 'cffgn_requests_total{method="GET",route="/health",status="200"} 1.0' in text
    assert 'cffgn_requests_total{method="POST",route="/grasp",status="413"} 1.0' in text
    assert 'route="unmatched",status="404"' in text
    assert "cffgn_request_latency_seconds_bucket" in text

    with TestClient(create_app(Settings(model_path=model_path), runner=runner)) as other:
        other.post("/grasp", files={"rgb": ("r", png(scene[0])), "depth": ("d", depth_png(scene[1]))})
        text = other.get("/metrics").text
    for stage in ("decode", "preprocess", "inference", "postprocess", "total"):
        assert f'cffgn_stage_latency_seconds_count{{stage="{stage}"}} 1.0' in text
    assert "route=\"/health\"" not in text  # one registry per app, nothing shared
    resident = metric_value(text, "cffgn_resident_memory_bytes")
    assert 10e6 < resident < 100e9  # this process's own size, read at the scrape
    assert "cffgn_memory_trims_total 0.0" in text  # a small request leaves nothing to give back


def test_lifespan_loads_and_warms_the_model(model_path):
    with TestClient(create_app(Settings(model_path=model_path, threads=1))) as loaded:
        assert loaded.get("/ready").json()["ready"] is True


def test_app_fails_clearly_on_a_missing_model(tmp_path):
    with pytest.raises(FileNotFoundError, match="CFFGN_MODEL"):
        with TestClient(create_app(Settings(model_path=tmp_path / "none.onnx"))):
            pass


def test_a_fixed_size_model_refuses_other_sizes_clearly(tmp_path, scene):
    pytest.importorskip("onnx")
    from tests.support.service import build_controlled_model

    fixed = build_controlled_model(tmp_path / "fixed.onnx", height=224, width=224)
    with TestClient(create_app(Settings(model_path=fixed, threads=1))) as fixed_client:
        ok = post_files(fixed_client, png(scene[0]), depth_png(scene[1]), roi="300,150,224,224")
        assert ok.status_code == 200 and math.hypot(ok.json()["grasps"][0]["x"] - 400,
                                                    ok.json()["grasps"][0]["y"] - 260) < 2
        assert_error(post_files(fixed_client, png(scene[0]), depth_png(scene[1]), size=320), 422, "unsupported_size")


def test_the_shipped_model_serves(scene):
    from service.settings import DEFAULT_MODEL

    if not DEFAULT_MODEL.is_file():
        pytest.skip("models/cffgn-synthetic.onnx is not committed yet")
    with TestClient(create_app(Settings(threads=1))) as shipped:  # the default settings load it
        model = shipped.get("/model").json()
        assert model["metadata"]["architecture"] == "cffgn"
        assert model["metadata"]["width_scale"] == "150.0"
        result = post_files(shipped, png(scene[0]), depth_png(scene[1]), roi=ROI, top_k=5).json()
    assert result["model"]["name"] == model["name"]
    for grasp in result["grasps"]:
        assert 300 <= grasp["x"] <= 500 and 180 <= grasp["y"] <= 330


# ----------------------------------------------------------------- settings
def test_settings_from_the_environment(tmp_path):
    settings = Settings.from_env({"CFFGN_MODEL": str(tmp_path / "m.onnx"), "CFFGN_THREADS": "3",
                                  "CFFGN_MAX_BODY_BYTES": "2048", "CFFGN_MAX_PIXELS": "100",
                                  "CFFGN_API_KEY": "k", "HOST": "0.0.0.0", "PORT": "9000", "CFFGN_WORKERS": ""})
    assert settings.model_path == tmp_path / "m.onnx"
    assert (settings.threads, settings.max_body_bytes, settings.max_pixels) == (3, 2048, 100)
    assert (settings.api_key, settings.host, settings.port, settings.workers) == ("k", "0.0.0.0", 9000, 2)
    defaults = Settings.from_env({})
    assert defaults.model_path.name == "cffgn-synthetic.onnx"
    assert (defaults.max_body_bytes, defaults.max_pixels, defaults.port) == (32 * 1024 * 1024, 4096 * 4096, 8000)
    with pytest.raises(ValueError, match="PORT"):
        Settings.from_env({"PORT": "eighty"})
    with pytest.raises(ValueError, match="CFFGN_THREADS"):
        Settings.from_env({"CFFGN_THREADS": "-2"})


def test_the_connection_cap_stays_below_the_open_file_limit():
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (512, hard))
    try:
        assert connection_cap(Settings(max_connections=16384)) == 512 - RESERVED_FILES
        assert connection_cap(Settings(max_connections=100)) == 100
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
    assert Settings.from_env({"CFFGN_MAX_CONNECTIONS": "64"}).max_connections == 64
    with pytest.raises(ValueError, match="CFFGN_MAX_CONNECTIONS"):
        Settings.from_env({"CFFGN_MAX_CONNECTIONS": "0"})


def test_maps_encoding_is_documented_little_endian_float16(client, scene):
    maps = post_files(client, png(scene[0]), depth_png(scene[1]), roi=ROI, size=SIZE).json()["maps"]
    assert maps["encoding"] == "float16-base64" and maps["dtype"] == "<f2"
    raw = base64.b64decode(maps["q"])
    assert len(raw) == 2 * maps["shape"][0] * maps["shape"][1]
    assert json.loads(json.dumps(maps)) == maps


# ----------------------------------------------------------------- camera and robot frames
def _rotation_from_quaternion(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_intrinsics_and_camera_to_base_give_hand_computed_poses(client, scene):
    rgb, depth = scene  # the disc's top is at 0.75 m, the table at 0.8 m
    fx, fy, cx, cy = 600.0, 610.0, 320.0, 240.0
    # A camera 1 m above the base looking straight down, its x axis along the base's -y.
    transform = [0, -1, 0, 0.5, -1, 0, 0, 0.1, 0, 0, -1, 1.0, 0, 0, 0, 1]
    response = post_files(client, png(rgb), depth_png(depth), roi=ROI, size=SIZE, fx=fx, fy=fy, cx=cx, cy=cy,
                          camera_to_base=",".join(str(v) for v in transform), maps="none")
    assert response.status_code == 200, response.text
    best = response.json()["grasps"][0]
    u, v, angle = best["x"], best["y"], best["angle"]

    camera = best["camera"]
    z = 0.75
    assert camera["depth"] == pytest.approx(z, abs=1e-6)
    assert camera["position"] == pytest.approx([(u - cx) * z / fx, (v - cy) * z / fy, z], abs=1e-6)
    assert camera["position"] == pytest.approx([0.1, 0.025 * 600 / 610, 0.75], abs=2e-3)  # the disc's centre
    assert camera["opening"] == pytest.approx(best["length"] * z / fx, rel=1e-6)
    assert camera["yaw"] == pytest.approx(-angle, abs=1e-9)
    opening_axis_camera = np.array([math.cos(angle), -math.sin(angle), 0.0])  # image (cos a, -sin a), y down
    assert _rotation_from_quaternion(camera["quaternion"])[:, 0] == pytest.approx(opening_axis_camera, abs=1e-6)

    base = best["base"]
    px, py, pz = camera["position"]
    assert base["position"] == pytest.approx([0.5 - py, 0.1 - px, 1.0 - pz], abs=1e-6)
    rotation = _rotation_from_quaternion(base["quaternion"])
    assert np.linalg.norm(base["quaternion"]) == pytest.approx(1.0, abs=1e-9)
    assert rotation[:, 0] == pytest.approx([-opening_axis_camera[1], -opening_axis_camera[0], 0.0], abs=1e-6)
    assert rotation[:, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)  # approach: straight down


def test_grasp_without_depth_under_it_has_no_pose(client, scene):
    rgb, depth = scene
    holed = depth.copy()
    cv2.circle(holed, CENTRE, 20, 0.0, -1)
    result = post_files(client, png(rgb), depth_png(holed), roi=ROI, fx=600, fy=600, cx=320, cy=240).json()
    best = result["grasps"][0]
    assert math.hypot(best["x"] - CENTRE[0], best["y"] - CENTRE[1]) < 2.0
    assert best["camera"] is None and best["base"] is None
    plain = post_files(client, png(rgb), depth_png(depth), roi=ROI).json()["grasps"][0]
    assert plain["camera"] is None and plain["base"] is None  # no intrinsics, no pose


def test_garbage_behind_every_magic_number_is_a_4xx(client, scene):
    """Random and cut-off files of each accepted format: always a JSON 4xx, never a server error."""
    rng = np.random.default_rng(0)
    rgb, depth = scene
    good = {"png": png(rgb), "jpeg": jpeg(rgb), "tiff": depth_tiff(depth), "npy": npy(depth),
            "png16": depth_png(depth)}
    payloads = []
    for data in good.values():
        for cut in (8, 16, 33, 100, len(data) // 3):
            payloads.append(data[:cut])
        noisy = bytearray(data)
        positions = rng.integers(8, len(noisy), 40)
        noisy[positions[0]:positions[0] + 1] = b"\xff"
        for p in positions:
            noisy[p] = rng.integers(0, 256)
        payloads.append(bytes(noisy))
        payloads.append(data[:8] + rng.integers(0, 256, 300, dtype=np.uint8).tobytes())
    for payload in payloads:
        for files in ({"rgb": ("r", payload), "depth": ("d", good["png16"])},
                      {"rgb": ("r", good["png"]), "depth": ("d", payload)}):
            response = client.post("/grasp", files=files, params={"maps": "none"})
            assert response.status_code in (200, 400, 413, 415, 422), response.text
            if response.status_code != 200:  # a corrupted pixel can still decode; anything else is refused
                assert set(response.json()) == {"error", "detail"}


# ----------------------------------------------------------------- raw frames (ROS sensor_msgs/Image-style)
def _raw_parts(rgb, depth):
    """The scene as bare pixels in every raw encoding, with the parameters that describe them."""
    height, width = depth.shape
    size = {"width": width, "height": height}
    millimetres = np.round(depth / 0.001).astype("<u2")
    return {
        "rgb8+16UC1": (rgb.tobytes(), millimetres.tobytes(), {"rgb_encoding": "rgb8", "depth_encoding": "16UC1"}),
        "bgr8+32FC1": (rgb[:, :, ::-1].tobytes(), (millimetres * 0.001).astype("<f4").tobytes(),
                       {"rgb_encoding": "bgr8", "depth_encoding": "32FC1"}),
        "rgb8+png16": (rgb.tobytes(), depth_png(depth), {"rgb_encoding": "rgb8"}),
    }, size


@pytest.mark.parametrize("case", ["rgb8+16UC1", "bgr8+32FC1", "rgb8+png16"])
def test_raw_frames_give_the_grasps_of_the_same_image_as_files(client, scene, case):
    parts, size = _raw_parts(*scene)
    rgb_bytes, depth_bytes, params = parts[case]
    expected = post_files(client, png(scene[0]), depth_png(scene[1]), roi=ROI, size=SIZE, top_k=3).json()
    raw = post_files(client, rgb_bytes, depth_bytes, roi=ROI, size=SIZE, top_k=3, **params, **size)
    assert raw.status_code == 200, raw.text
    got = raw.json()
    assert len(got["grasps"]) == len(expected["grasps"]) >= 1
    for a, b in zip(got["grasps"], expected["grasps"]):
        assert [a[k] for k in ("x", "y", "angle", "quality")] == pytest.approx([b[k] for k in ("x", "y", "angle", "quality")],
                                                                             abs=1e-5)
    assert decode_map(got["maps"], "q") == pytest.approx(decode_map(expected["maps"], "q"), abs=1e-3)

    body = {"rgb": base64.b64encode(rgb_bytes).decode(), "depth": base64.b64encode(depth_bytes).decode(),
            "roi": ROI, "size": SIZE, "top_k": 3, "maps": "none", **params, **size}
    as_json = client.post("/grasp", json=body)
    assert as_json.status_code == 200, as_json.text
    assert [g["x"] for g in as_json.json()["grasps"]] == pytest.approx([g["x"] for g in got["grasps"]], abs=1e-6)


def test_raw_frames_are_views_of_the_uploaded_bytes():
    from service.images import decode_raw_depth, decode_raw_rgb

    bgr = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    data = bgr.tobytes()
    rgb = decode_raw_rgb(data, "bgr8", 3, 2, max_pixels=6)
    assert rgb.tolist() == bgr[:, :, ::-1].tolist()
    assert np.shares_memory(rgb, np.frombuffer(data, np.uint8))  # no copy of the frame
    metres = np.array([[0.5, 0.0], [np.nan, 1.25]], "<f4")
    depth = decode_raw_depth(metres.tobytes(), "32FC1", 2, 2, max_pixels=4)
    assert depth.dtype == np.float32 and np.array_equal(depth, metres, equal_nan=True)
    scaled = decode_raw_depth(np.array([[1000, 0]], "<u2").tobytes(), "16UC1", 2, 1, max_pixels=4, depth_scale=0.0005)
    assert scaled.tolist() == [[0.5, 0.0]]


def test_raw_frames_that_do_not_add_up_are_4xx(client, scene):
    parts, size = _raw_parts(*scene)
    rgb_bytes, depth_bytes, params = parts["rgb8+16UC1"]
    response = post_files(client, rgb_bytes[:-3], depth_bytes, **params, **size)
    assert_error(response, 400, "raw_size_mismatch")
    assert "rgb8 at 640 x 480 is 921600 bytes" in response.json()["detail"] and "921597" in response.json()["detail"]
    assert_error(post_files(client, rgb_bytes, depth_bytes + b"\0\0", **params, **size), 400, "raw_size_mismatch")
    # Width and height swapped: the byte count matches, the shape does not match the other part.
    swapped = {"width": size["height"], "height": size["width"]}
    assert_error(post_files(client, rgb_bytes, depth_png(scene[1]), rgb_encoding="rgb8", **swapped), 422,
                 "size_mismatch")
    missing = post_files(client, rgb_bytes, depth_bytes, **params, width=640)
    assert_error(missing, 422, "invalid_parameter")
    assert "need both width and height" in missing.json()["detail"]
    assert_error(post_files(client, png(scene[0]), depth_png(scene[1]), **size), 422, "invalid_parameter")
    assert_error(post_files(client, rgb_bytes, depth_bytes, rgb_encoding="mono8", depth_encoding="16UC1", **size),
                 422, "invalid_parameter")
    # Over the pixel limit (1024 x 1024 here): refused on the declaration, whatever the bytes.
    huge = post_files(client, b"\0" * 12, b"\0" * 8, **params, width=2000, height=2000)
    assert_error(huge, 413, "too_many_pixels")
    body = {"rgb": base64.b64encode(rgb_bytes).decode(), "depth": base64.b64encode(depth_bytes[:-2]).decode(),
            **params, **size}
    assert_error(client.post("/grasp", json=body), 400, "raw_size_mismatch")


def test_depth_in_other_units_is_refused_with_what_to_send(client, scene):
    rgb, depth = scene
    answer = post_files(client, png(rgb), npy(depth * 1000))
    assert answer.status_code == 422
    detail = answer.json()["detail"]
    assert "metres" in detail and "millimetres" in detail and "depth_scale" in detail
    # The bounds: a scene 19 m away is still a depth in metres; sparse valid pixels are found too.
    assert post_files(client, png(rgb), npy(depth * 19 / float(np.median(depth)))).status_code == 200
    sparse = np.zeros_like(depth)
    sparse[::97, ::89] = 900.0
    assert_error(post_files(client, png(rgb), npy(sparse)), 422, "implausible_depth")
