"""The Python SDK against a live server, with numpy arrays: typed grasps and poses, lens distortion,
typed errors carrying the service's code, the async variant, and how frames are sent."""
from __future__ import annotations

import asyncio
import math

import httpx
import numpy as np
import pytest

from grasp.camera import CameraModel, Intrinsics
from service.client import (AsyncGraspClient, GraspClient, RequestRejected, ServiceTimeout, ServiceUnreachable,
                            Unauthorized, raw_frames, takes_raw_frames)
from service.schemas import GraspResult
from service.settings import Settings
from tests.support.live import free_socket, model_path, running_server, server  # noqa: F401 (fixtures)
from tests.support.service import disc_scene

CENTRE = (330, 250)
K = Intrinsics(600.0, 600.0, 320.0, 240.0)
DISTORTED = CameraModel(K, "plumb_bob", (-0.3, 0.1, 0.002, -0.001, 0.0))
CAMERA_TO_BASE = np.array([[0, -1, 0, 0.5], [-1, 0, 0, 0.1], [0, 0, -1, 1.2], [0, 0, 0, 1]], float)


@pytest.fixture(scope="module")
def client(server):  # noqa: F811 (the fixture imported above)
    with GraspClient(server, timeout=30) as sdk:
        yield sdk


def test_numpy_frames_give_typed_grasps_with_camera_and_base_poses(client, server):  # noqa: F811
    rgb, depth = disc_scene(centre=CENTRE)
    # rotations=1: the controlled model's constant angle is blind to orientation, so the turns of
    # rotations=auto would cancel it and leave a quality of 0 (tests/test_rotations.py).
    grasps = client.detect(rgb, depth, camera=K, top_k=2, camera_to_base=CAMERA_TO_BASE, rotations=1)
    # This server takes raw frames (asked once, then kept): the numpy arrays went as bare pixels.
    assert client.raw is True and takes_raw_frames(httpx.get(f"{server}/openapi.json").json())
    with GraspClient(server, raw=False) as encoded:  # PNG and .npy, whatever the server also takes
        assert encoded.detect(rgb, depth, camera=K, top_k=2, camera_to_base=CAMERA_TO_BASE, rotations=1) == grasps
    best = grasps[0]
    assert isinstance(best, GraspResult)
    assert math.hypot(best.x - CENTRE[0], best.y - CENTRE[1]) < 2.0 and 0 < best.quality <= 1
    x, y, z = best.camera.position
    assert z == pytest.approx(0.75, abs=0.01)  # the disc's top
    assert (x, y) == pytest.approx(((best.x - K.cx) * z / K.fx, (best.y - K.cy) * z / K.fy))
    assert best.base.position == pytest.approx([0.5 - y, 0.1 - x, 1.2 - z])

    millimetres = np.round(depth * 1000).astype(np.uint16)  # uint16 depth goes as a 16-bit PNG
    again = client.detect(rgb, millimetres, camera={"fx": 600, "fy": 600, "cx": 320, "cy": 240})[0]
    assert (again.x, again.y) == pytest.approx((best.x, best.y), abs=0.5)
    assert again.camera.position == pytest.approx(best.camera.position, abs=1e-3)


def test_lens_distortion_moves_the_pose_to_the_undistorted_ray(client):
    rgb, depth = disc_scene(centre=(560, 400))  # off-centre, where distortion matters
    roi = (400, 240, 224, 224)
    pinhole = client.detect(rgb, depth, camera=K, roi=roi, camera_to_base=CAMERA_TO_BASE)[0]
    distorted = client.detect(rgb, depth, camera=DISTORTED, roi=roi, camera_to_base=CAMERA_TO_BASE)[0]
    assert math.hypot(pinhole.x - 560, pinhole.y - 400) < 2.0
    assert (distorted.x, distorted.y, distorted.camera.depth) == (pinhole.x, pinhole.y, pinhole.camera.depth)
    expected = DISTORTED.point(pinhole.x, pinhole.y, pinhole.camera.depth)
    assert distorted.camera.position == pytest.approx(expected, abs=1e-9)
    # Barrel distortion: the point lies further out than the pinhole model puts it (by about 3 cm here).
    assert np.linalg.norm(distorted.camera.position[:2]) > np.linalg.norm(pinhole.camera.position[:2]) + 0.02
    x, y, z = expected
    assert distorted.base.position == pytest.approx([0.5 - y, 0.1 - x, 1.2 - z])


def test_rejected_requests_raise_typed_errors_with_the_service_code(client, server):  # noqa: F811
    rgb, depth = disc_scene()
    with pytest.raises(RequestRejected) as error:
        client.detect(rgb, depth, roi=(600, 400, 224, 224))
    assert (error.value.status, error.value.code) == (422, "invalid_roi")
    assert "does not lie inside" in error.value.detail
    with pytest.raises(RequestRejected) as error:
        client.detect(rgb, depth, top_k=0)
    assert (error.value.status, error.value.code) == (422, "invalid_parameter")
    with pytest.raises(ValueError, match="rgb is 640 x 480 but depth is 640 x 100"):
        client.detect(rgb, depth[:100])  # caught before sending
    with pytest.raises(ValueError, match="camera info is for 1280 x 720 images"):
        client.detect(rgb, depth, camera=CameraModel(K, width=1280, height=720))


def test_connection_failures_and_timeouts_are_typed(server):  # noqa: F811
    sock = free_socket()  # bound, never listening: nothing answers there
    rgb, depth = disc_scene()
    with GraspClient(f"http://127.0.0.1:{sock.getsockname()[1]}", raw=False) as nowhere:
        with pytest.raises(ServiceUnreachable) as error:
            nowhere.detect(rgb, depth)
    sock.close()
    assert error.value.status is None and error.value.code == "unreachable"
    with GraspClient(server, timeout=0.001, raw=False) as impatient:
        with pytest.raises(ServiceTimeout):
            impatient.detect(rgb, depth)


def test_a_missing_api_key_is_unauthorized(model_path):  # noqa: F811
    settings = Settings(model_path=model_path, threads=1, api_key="secret")
    rgb, depth = disc_scene(centre=CENTRE)
    with running_server(settings) as url:
        with GraspClient(url) as anonymous, pytest.raises(Unauthorized) as error:
            anonymous.detect(rgb, depth)
        assert (error.value.status, error.value.code) == (401, "unauthorized")
        with GraspClient(url, api_key="secret") as keyed:
            assert keyed.detect(rgb, depth, rotations=1)[0].quality > 0


def test_the_async_client_answers_as_the_blocking_one(client, server):  # noqa: F811
    scenes = [disc_scene(centre=(300 + 15 * i, 230 + 10 * i)) for i in range(4)]

    async def all_at_once():
        async with AsyncGraspClient(server) as sdk:
            return await asyncio.gather(*(sdk.detect(rgb, depth, camera=DISTORTED) for rgb, depth in scenes))

    for (rgb, depth), grasps in zip(scenes, asyncio.run(all_at_once())):
        blocking = client.detect(rgb, depth, camera=DISTORTED)[0]
        assert grasps[0].camera.position == pytest.approx(blocking.camera.position)


def test_raw_frames_are_sent_where_the_server_documents_them():
    spec = {"paths": {"/grasp": {"post": {"parameters": [{"name": "top_k", "in": "query"}]}}}}
    assert not takes_raw_frames(spec) and not takes_raw_frames({})
    spec["paths"]["/grasp"]["post"]["parameters"].append({"name": "rgb_encoding", "in": "query"})
    assert takes_raw_frames(spec)
    rgb, depth = disc_scene(width=64, height=48)
    rgb_bytes, depth_bytes, params = raw_frames(rgb, depth)
    assert params == {"rgb_encoding": "rgb8", "depth_encoding": "32FC1", "width": 64, "height": 48}
    assert np.array_equal(np.frombuffer(rgb_bytes, np.uint8).reshape(48, 64, 3), rgb)
    assert np.array_equal(np.frombuffer(depth_bytes, np.float32).reshape(48, 64), depth)
    millimetres = np.round(depth * 1000).astype(np.uint16)
    _, depth_bytes, params = raw_frames(rgb, millimetres)
    assert params["depth_encoding"] == "16UC1"
    assert np.array_equal(np.frombuffer(depth_bytes, "<u2").reshape(48, 64), millimetres)
