"""The Open Inference Protocol (KServe v2) routes, through Triton's own HTTP client against the real
server process: health, metadata, inference with binary and with JSON tensors, equal to
onnxruntime on the same ONNX file; the frames-to-grasps model equal to POST /grasp; and the
protocol's errors."""
from __future__ import annotations

import json

import cv2
import httpx
import numpy as np
import onnxruntime as ort
import pytest
import tritonclient.http as triton
from tritonclient.utils import InferenceServerException

from bench.server import ServerProcess
from export.onnx_export import parity_inputs
from service.settings import DEFAULT_MODEL, REPO_ROOT
from service.v2 import HEADER_LENGTH

OUTPUTS = ("q", "cos2", "sin2", "width")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    log = tmp_path_factory.mktemp("v2-server") / "server.log"
    with ServerProcess(DEFAULT_MODEL, log, env={"CFFGN_THREADS": "1", "CFFGN_WORKERS": "2"}) as process:
        yield process


@pytest.fixture(scope="module")
def client(server):
    connection = triton.InferenceServerClient(server.url.removeprefix("http://"))
    yield connection
    connection.close()


def _onnxruntime(batch: np.ndarray) -> dict[str, np.ndarray]:
    session = ort.InferenceSession(str(DEFAULT_MODEL), providers=["CPUExecutionProvider"])
    return dict(zip(OUTPUTS, session.run(list(OUTPUTS), {"rgbd": batch})))


def test_health_and_metadata_through_the_triton_client(client):
    assert client.is_server_live()
    assert client.is_server_ready()
    assert client.is_model_ready("cffgn")
    assert "binary_tensor_data" in client.get_server_metadata()["extensions"]
    metadata = client.get_model_metadata("cffgn")
    assert metadata["platform"] == "onnxruntime_onnx"
    assert metadata["inputs"] == [{"name": "rgbd", "datatype": "FP32", "shape": [-1, 4, -1, -1]}]
    assert [(o["name"], o["datatype"], o["shape"]) for o in metadata["outputs"]] == [
        (name, "FP32", [-1, 1, -1, -1]) for name in OUTPUTS]


@pytest.mark.parametrize("binary", [True, False])
def test_infer_equals_onnxruntime_on_the_same_file(client, binary):
    batch = parity_inputs(2, 224, 224, seed=3) if binary else parity_inputs(1, 64, 96, seed=4)
    tensor = triton.InferInput("rgbd", list(batch.shape), "FP32")
    tensor.set_data_from_numpy(batch, binary_data=binary)
    requested = [triton.InferRequestedOutput(name, binary_data=binary) for name in OUTPUTS]
    result = client.infer("cffgn", [tensor], outputs=requested, request_id="frame-7")
    expected = _onnxruntime(batch)
    response = result.get_response()
    assert response["model_name"] == "cffgn" and response["id"] == "frame-7"
    for name in OUTPUTS:
        got = result.as_numpy(name)
        assert got.shape == (batch.shape[0], 1, *batch.shape[2:]) and got.dtype == np.float32
        np.testing.assert_allclose(got, expected[name], atol=1e-5, rtol=0)
    # No outputs named: all four, in binary (the client asks for binary_data_output).
    everything = client.infer("cffgn", [tensor])
    np.testing.assert_allclose(everything.as_numpy("width"), expected["width"], atol=1e-5, rtol=0)


def test_protocol_errors_reach_the_triton_client(client):
    with pytest.raises(InferenceServerException, match="unknown model 'ggcnn'") as unknown:
        client.get_model_metadata("ggcnn")
    assert unknown.value.status() == "404"
    odd = triton.InferInput("rgbd", [1, 4, 50, 64], "FP32")
    odd.set_data_from_numpy(np.zeros((1, 4, 50, 64), np.float32))
    with pytest.raises(InferenceServerException, match="multiples of 32") as bad:
        client.infer("cffgn", [odd])
    assert bad.value.status() == "400"
    three = triton.InferInput("rgbd", [1, 3, 64, 64], "FP32")
    three.set_data_from_numpy(np.zeros((1, 3, 64, 64), np.float32))
    with pytest.raises(InferenceServerException, match=r"shape \[N, 4, H, W\]"):
        client.infer("cffgn", [three])


def _binary_request(shape, payload: bytes, declared: int | None = None) -> tuple[bytes, dict]:
    header = json.dumps({"inputs": [{"name": "rgbd", "shape": shape, "datatype": "FP32",
                                     "parameters": {"binary_data_size": len(payload) if declared is None else declared}}],
                         "outputs": [{"name": "q", "parameters": {"binary_data": True}}]}).encode()
    return header + payload, {HEADER_LENGTH: str(len(header)), "Content-Type": "application/octet-stream"}


def test_binary_bodies_that_do_not_add_up_are_400s(server):
    url = server.url + "/v2/models/cffgn/infer"
    good = np.zeros((1, 4, 32, 32), "<f4").tobytes()
    body, headers = _binary_request([1, 4, 32, 32], good)
    answer = httpx.post(url, content=body, headers=headers)
    assert answer.status_code == 200, answer.text
    length = int(answer.headers[HEADER_LENGTH])
    document = json.loads(answer.content[:length])
    assert document["outputs"][0]["parameters"]["binary_data_size"] == len(answer.content) - length == 32 * 32 * 4

    for body, headers, message in [
        (*_binary_request([1, 4, 32, 32], good[:-4]), "binary_data_size says 16380"),
        (*_binary_request([1, 4, 32, 32], good + b"\0\0\0\0", declared=len(good)), "4 bytes follow the header"),
        (body, {**headers, HEADER_LENGTH: "99999999"}, "does not fit"),
        (body, {**headers, HEADER_LENGTH: "ten"}, "must be an integer"),
        (b'{"inputs": []}', {}, "inputs"),
        (b"not json", {}, "Invalid JSON"),
    ]:
        answer = httpx.post(url, content=body, headers=headers)
        assert answer.status_code == 400, answer.text
        assert set(answer.json()) == {"error"} and message in answer.json()["error"], answer.json()


def test_values_json_cannot_carry_are_400s_not_500s(server):
    url = server.url + "/v2/models/cffgn/infer"
    count = 4 * 32 * 32

    def tensor(data, **parameters):
        return {"name": "rgbd", "shape": [1, 4, 32, 32], "datatype": "FP32", "data": data, "parameters": parameters}

    nan_binary = np.zeros((1, 4, 32, 32), "<f4")
    nan_binary[0, 0, 3, 3] = np.nan
    for body, headers, message in [
        # JSON null becomes NaN in an FP32 array; a network input never holds one.
        (json.dumps({"inputs": [tensor([None] + [0.0] * (count - 1))]}).encode(), {}, "holds NaN or infinite"),
        (*_binary_request([1, 4, 32, 32], nan_binary.tobytes()), "holds NaN or infinite"),
        # Finite, but far outside the network's range: its outputs overflow.
        (json.dumps({"inputs": [tensor([3e38] * count)]}).encode(), {}, "JSON cannot carry"),
        # A string is not a flag: bool("false") would have sent binary outputs.
        (json.dumps({"inputs": [tensor([0.0] * count)], "parameters": {"binary_data_output": "false"}}).encode(), {},
         "must be true or false"),
    ]:
        answer = httpx.post(url, content=body, headers={"Content-Type": "application/json", **headers})
        assert answer.status_code == 400, answer.text
        assert message in answer.json()["error"], answer.json()


def test_the_model_routes_need_the_api_key_where_there_is_one():
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings

    with TestClient(create_app(Settings(model_path=DEFAULT_MODEL, threads=1, api_key="k"))) as local:
        assert local.get("/v2/health/live").status_code == 200  # probes need no key
        assert local.get("/v2/health/ready").json() == {"ready": True}
        refused = local.get("/v2/models/cffgn")
        assert refused.status_code == 401 and "X-API-Key" in refused.json()["detail"]
        assert local.get("/v2/models/cffgn", headers={"X-API-Key": "k"}).json()["platform"] == "onnxruntime_onnx"


EXAMPLES = REPO_ROOT / "service" / "static" / "examples"  # the page's bundled scene: PNG + 16-bit PNG (mm)


def _frame_inputs(rgb: np.ndarray, depth: np.ndarray, binary: bool = True) -> list:
    tensors = [triton.InferInput("rgb", list(rgb.shape), "UINT8"),
               triton.InferInput("depth", list(depth.shape), "UINT16" if depth.dtype == np.uint16 else "FP32")]
    for tensor, array in zip(tensors, (rgb, depth)):
        tensor.set_data_from_numpy(array, binary_data=binary)
    return tensors


def test_the_grasps_model_answers_what_post_grasp_answers(server, client):
    rgb_png, depth_png = (EXAMPLES / "scene-rgb.png").read_bytes(), (EXAMPLES / "scene-depth.png").read_bytes()
    rgb = np.ascontiguousarray(cv2.imdecode(np.frombuffer(rgb_png, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1])
    depth = cv2.imdecode(np.frombuffer(depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    metadata = client.get_model_metadata("cffgn-grasps")
    assert [i["name"] for i in metadata["inputs"]] == ["rgb", "depth"]
    assert metadata["outputs"] == [{"name": "grasps", "datatype": "FP32", "shape": [-1, 6]}]
    expected = httpx.post(server.url + "/grasp", files={"rgb": ("rgb.png", rgb_png), "depth": ("depth.png", depth_png)},
                          params={"top_k": 5, "maps": "none"}, timeout=60).json()["grasps"]
    assert len(expected) >= 2
    columns = ("x", "y", "angle", "length", "width", "quality")
    for binary in (True, False):
        result = client.infer("cffgn-grasps", _frame_inputs(rgb, depth, binary), parameters={"top_k": 5},
                              outputs=[triton.InferRequestedOutput("grasps", binary_data=binary)])
        got = result.as_numpy("grasps")
        assert got.shape == (len(expected), 6)
        np.testing.assert_allclose(got, [[g[c] for c in columns] for g in expected], rtol=1e-6, atol=1e-5)
    # Depth in metres (FP32), a ROI, the test-time rotations and roi=auto as /grasp takes them.
    for where in ({"roi": "48,8,224,224", "rotations": 1}, {"roi": "48,8,224,224", "rotations": 4},
                  {"roi": "auto", "size": "native", "rotations": 1}):
        metres = client.infer("cffgn-grasps", _frame_inputs(rgb, depth.astype(np.float32) * np.float32(0.001)),
                              parameters={"top_k": 2, "checks": False, **where})
        plain = httpx.post(server.url + "/grasp", files={"rgb": ("rgb.png", rgb_png), "depth": ("depth.png", depth_png)},
                           params={"top_k": 2, "checks": "false", "maps": "none", **where}).json()["grasps"]
        np.testing.assert_allclose(metres.as_numpy("grasps"), [[g[c] for c in columns] for g in plain],
                                   rtol=1e-6, atol=1e-5)


def test_the_grasps_model_refuses_frames_and_parameters_that_do_not_fit(client):
    rgb, depth = np.zeros((10, 10, 3), np.uint8), np.full((10, 12), 800, np.uint16)
    with pytest.raises(InferenceServerException, match=r"rgb is 10 x 10 but depth is 12 x 10") as mismatch:
        client.infer("cffgn-grasps", _frame_inputs(rgb, depth))
    assert mismatch.value.status() == "400"
    with pytest.raises(InferenceServerException, match="invalid parameters: tpo_k"):
        client.infer("cffgn-grasps", _frame_inputs(rgb, depth[:, :10]), parameters={"tpo_k": 3})
    with pytest.raises(InferenceServerException, match="no_valid_depth"):
        client.infer("cffgn-grasps", _frame_inputs(rgb, np.zeros((10, 10), np.uint16)))
    wrong = triton.InferInput("rgb", [10, 10, 3], "FP32")
    wrong.set_data_from_numpy(rgb.astype(np.float32))
    with pytest.raises(InferenceServerException, match="input 'rgb' must be UINT8"):
        client.infer("cffgn-grasps", [wrong, _frame_inputs(rgb, depth[:, :10])[1]])
