"""The Open Inference Protocol (KServe v2, Triton's HTTP/REST API) over the loaded model.

Two models. ``cffgn`` is the network: input ``rgbd`` FP32 ``[N, 4, H, W]`` (the network input that
``grasp.inputs.make_input`` builds; H and W multiples of 32), outputs ``q``, ``cos2``, ``sin2``,
``width`` FP32 ``[N, 1, H, W]``, exactly what onnxruntime gives for the same file.
``cffgn-grasps`` is POST /grasp as tensors: inputs ``rgb`` UINT8 ``[H, W, 3]`` (RGB order) and
``depth`` FP32 ``[H, W]`` (metres) or UINT16 (times the ``depth_scale`` parameter), the request's
``parameters`` being /grasp's (roi, size, top_k, checks, intrinsics, ...); output ``grasps`` FP32
``[K, 6]``: x, y, angle, length, width, quality of each grasp, best first.

Tensors come as JSON (``data``, row-major) or with the binary tensor extension: the body is a JSON
header of ``Inference-Header-Content-Length`` bytes followed by the inputs' little-endian bytes in
input order; outputs asked for with ``"binary_data": true`` (or all, with the request parameter
``binary_data_output``) come back the same way. Errors are ``{"error": MESSAGE}``, as the protocol
says: 400 for a bad request, 404 for an unknown model, 503 while the model loads.
"""
from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from grasp.constants import CHANNELS, SIZE_MULTIPLE
from grasp.maps import MAP_NAMES
from service.errors import ServiceError, validation_message
from grasp.imageio import metres_from_units
from service.pipeline import grasp_response
from service.runner import GraspRunner, PredictionError
from service.schemas import ERROR_RESPONSES, GraspOptions
from service.workers import run_in_worker

MODEL_NAME = "cffgn"
GRASPS_MODEL_NAME = "cffgn-grasps"
MODEL_VERSION = "1"
HEADER_LENGTH = "Inference-Header-Content-Length"
EXTENSIONS = ["binary_tensor_data"]
DATATYPES = {"FP32": np.dtype("<f4"), "UINT8": np.dtype("u1"), "UINT16": np.dtype("<u2")}
GRASP_COLUMNS = ("x", "y", "angle", "length", "width", "quality")
# Request parameters of the protocol itself; the rest of cffgn-grasps' parameters are /grasp's.
PROTOCOL_PARAMETERS = ("binary_data_output", "priority", "timeout")


class ProtocolError(Exception):
    """A request the Open Inference Protocol refuses; rendered as ``{"error": message}``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


def protocol_error_response(error: ProtocolError) -> JSONResponse:
    return JSONResponse({"error": error.message}, status_code=error.status)


# ----------------------------------------------------------------- the protocol's documents
class TensorMetadata(BaseModel):
    name: str
    datatype: str
    shape: list[int] = Field(description="-1 for a dimension of any size.")


class ModelMetadata(BaseModel):
    name: str
    versions: list[str]
    platform: str
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]


class ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str]


class RequestInput(BaseModel):
    model_config = ConfigDict(extra="allow")

    name: str
    shape: list[Annotated[int, Field(ge=0)]]
    datatype: str
    parameters: dict[str, Any] = {}
    data: list | None = None


class RequestOutput(BaseModel):
    model_config = ConfigDict(extra="allow")

    name: str
    parameters: dict[str, Any] = {}


class InferenceRequest(BaseModel):
    model_config = ConfigDict(extra="allow")

    id: str | None = None
    parameters: dict[str, Any] = {}
    inputs: list[RequestInput] = Field(min_length=1)
    outputs: list[RequestOutput] | None = None


class Liveness(BaseModel):
    live: Literal[True] = True


class ServerReadiness(BaseModel):
    ready: bool


class ModelReadiness(ServerReadiness):
    name: str


# ----------------------------------------------------------------- the two models
def _dims(shape) -> list[int]:
    return [d if isinstance(d, int) else -1 for d in shape]


def _pixel_limit(pixels: int, max_pixels: int) -> None:
    if pixels > max_pixels:
        raise ProtocolError(400, f"{pixels} pixels is over the limit of {max_pixels} pixels")


@dataclass(frozen=True)
class ServedModel:
    """One model of the protocol: what its inputs may be (checked before their data is read) and
    how a request is answered (in a worker thread)."""

    name: str
    inputs: Callable[[GraspRunner], dict[str, tuple[str, ...]]]  # input name -> the datatypes it takes
    metadata: Callable[[GraspRunner], ModelMetadata]
    check: Callable[[dict[str, list[int]], GraspRunner, int], None]  # input shapes, runner, max_pixels
    run: Callable[[Request, GraspRunner, dict[str, np.ndarray], dict[str, Any]], dict[str, np.ndarray]]


def _network_metadata(runner: GraspRunner) -> ModelMetadata:
    dims = _dims(runner.session.get_inputs()[0].shape)
    return ModelMetadata(
        name=MODEL_NAME, versions=[MODEL_VERSION], platform="onnxruntime_onnx",  # Triton's name for it
        inputs=[TensorMetadata(name=runner.input_name, datatype="FP32", shape=dims)],
        outputs=[TensorMetadata(name=name, datatype="FP32", shape=[dims[0], 1, *dims[2:]]) for name in MAP_NAMES],
    )


def _check_network_input(shapes: dict[str, list[int]], runner: GraspRunner, max_pixels: int) -> None:
    shape = shapes[runner.input_name]
    if len(shape) != 4 or shape[1] != len(CHANNELS):
        raise ProtocolError(400, f"input '{runner.input_name}' must have shape [N, {len(CHANNELS)}, H, W], got {shape}")
    batch, _, height, width = shape
    if min(batch, height, width) < 1:
        raise ProtocolError(400, f"input '{runner.input_name}' has an empty dimension: {shape}")
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
        raise ProtocolError(400, f"input height and width must be multiples of {SIZE_MULTIPLE}, got {height} x {width}")
    if runner.fixed_size and (height, width) != runner.fixed_size:
        raise ProtocolError(400, f"this model only takes {runner.fixed_size[0]} x {runner.fixed_size[1]} inputs, "
                                 f"got {height} x {width}")
    _pixel_limit(batch * height * width, max_pixels)


def _run_network(request: Request, runner: GraspRunner, inputs: dict[str, np.ndarray],
                 parameters: dict[str, Any]) -> dict[str, np.ndarray]:
    tensor = inputs[runner.input_name]
    if not np.isfinite(tensor).all():  # make_input's tensors always are; NaN in gives NaN out
        raise ProtocolError(400, f"input '{runner.input_name}' holds NaN or infinite values")
    return runner.run_batch(tensor)


def _grasps_metadata(runner: GraspRunner) -> ModelMetadata:
    return ModelMetadata(
        name=GRASPS_MODEL_NAME, versions=[MODEL_VERSION], platform="python",
        inputs=[TensorMetadata(name="rgb", datatype="UINT8", shape=[-1, -1, 3]),
                TensorMetadata(name="depth", datatype="FP32", shape=[-1, -1])],  # or UINT16 x depth_scale
        outputs=[TensorMetadata(name="grasps", datatype="FP32", shape=[-1, len(GRASP_COLUMNS)])],
    )


def _check_frames(shapes: dict[str, list[int]], runner: GraspRunner, max_pixels: int) -> None:
    rgb, depth = shapes["rgb"], shapes["depth"]
    if len(rgb) != 3 or rgb[2] != 3 or len(depth) != 2 or min(depth) < 1:
        raise ProtocolError(400, f"inputs must be rgb [H, W, 3] and depth [H, W], got {rgb} and {depth}")
    if rgb[:2] != depth:
        raise ProtocolError(400, f"rgb is {rgb[1]} x {rgb[0]} but depth is {depth[1]} x {depth[0]} (width x height)")
    _pixel_limit(depth[0] * depth[1], max_pixels)


def _grasp_options(parameters: dict[str, Any]) -> GraspOptions:
    given = {k: v for k, v in parameters.items() if k not in PROTOCOL_PARAMETERS}
    try:
        return GraspOptions.model_validate({**given, "maps": "none"})
    except ValidationError as error:
        raise ProtocolError(400, f"invalid parameters: {validation_message(error.errors(), 'parameters')}") from None


def _run_grasps(request: Request, runner: GraspRunner, inputs: dict[str, np.ndarray],
                parameters: dict[str, Any]) -> dict[str, np.ndarray]:
    start = time.perf_counter()
    options = _grasp_options(parameters)
    depth = inputs["depth"]
    if depth.dtype.kind == "u":
        depth = metres_from_units(depth, options.depth_scale)
    try:
        answer = grasp_response(runner, inputs["rgb"], depth, options, request.app.state.settings.gripper, start)
    except (PredictionError, ServiceError) as error:  # the frames or parameters, as /grasp would say
        raise ProtocolError(400, f"{error.code}: {error.detail}") from None
    rows = [[getattr(g, column) for column in GRASP_COLUMNS] for g in answer.grasps]
    return {"grasps": np.array(rows, np.float32).reshape(len(rows), len(GRASP_COLUMNS))}


MODELS = {
    MODEL_NAME: ServedModel(MODEL_NAME, lambda runner: {runner.input_name: ("FP32",)}, _network_metadata,
                            _check_network_input, _run_network),
    GRASPS_MODEL_NAME: ServedModel(GRASPS_MODEL_NAME, lambda runner: {"rgb": ("UINT8",), "depth": ("FP32", "UINT16")},
                                   _grasps_metadata, _check_frames, _run_grasps),
}


# ----------------------------------------------------------------- reading and writing tensors
def _runner(request: Request) -> GraspRunner:
    runner = getattr(request.app.state, "runner", None)
    if runner is None or not runner.warm:
        raise ProtocolError(503, "the model is not loaded yet")
    return runner


def _model(request: Request, model_name: str) -> tuple[ServedModel, GraspRunner]:
    served = MODELS.get(model_name)
    if served is None:
        raise ProtocolError(404, f"unknown model '{model_name}' (this server has {', '.join(MODELS)})")
    return served, _runner(request)


def _split_body(body: bytes, header_length: str | None) -> tuple[bytes, memoryview]:
    """The JSON header and the binary tensor data after it."""
    if header_length is None:
        return body, memoryview(b"")
    try:
        length = int(header_length)
    except ValueError:
        raise ProtocolError(400, f"{HEADER_LENGTH} must be an integer, got '{header_length}'") from None
    if not 0 < length <= len(body):
        raise ProtocolError(400, f"{HEADER_LENGTH} {length} does not fit the {len(body)}-byte body")
    return body[:length], memoryview(body)[length:]


def _parse_request(header: bytes) -> InferenceRequest:
    try:
        return InferenceRequest.model_validate_json(header)
    except ValidationError as error:
        raise ProtocolError(400, f"invalid inference request: {validation_message(error.errors(), 'body')}") from None


def _input_arrays(request: InferenceRequest, binary: memoryview, served: ServedModel, runner: GraspRunner,
                  max_pixels: int) -> dict[str, np.ndarray]:
    """The inputs, checked (names, types, shapes, byte counts) before any data is read."""
    accepted = served.inputs(runner)
    names = [t.name for t in request.inputs]
    if sorted(names) != sorted(accepted):
        raise ProtocolError(400, f"model '{served.name}' takes the inputs {list(accepted)}, got {names}")
    for tensor in request.inputs:
        if tensor.datatype not in accepted[tensor.name]:
            raise ProtocolError(400, f"input '{tensor.name}' must be {' or '.join(accepted[tensor.name])}, "
                                     f"got {tensor.datatype}")
    served.check({t.name: t.shape for t in request.inputs}, runner, max_pixels)
    arrays, offset = {}, 0
    for tensor in request.inputs:
        dtype, count = DATATYPES[tensor.datatype], math.prod(tensor.shape)
        size = tensor.parameters.get("binary_data_size")
        if size is not None:
            expected = count * dtype.itemsize
            if tensor.data is not None:
                raise ProtocolError(400, f"input '{tensor.name}' has both binary_data_size and data")
            if size != expected or offset + expected > len(binary):
                raise ProtocolError(400, f"input '{tensor.name}' of shape {tensor.shape} is {expected} bytes of "
                                         f"{tensor.datatype}; binary_data_size says {size} and "
                                         f"{len(binary) - offset} bytes are left after the header")
            arrays[tensor.name] = np.frombuffer(binary[offset:offset + expected], dtype).reshape(tensor.shape)
            offset += expected
            continue
        if tensor.data is None:
            raise ProtocolError(400, f"input '{tensor.name}' has neither data nor binary_data_size")
        try:
            values = np.asarray(tensor.data, dtype)
        except (TypeError, ValueError, OverflowError):
            raise ProtocolError(400, f"input '{tensor.name}': data must be {tensor.datatype} numbers") from None
        if values.size != count:
            raise ProtocolError(400, f"input '{tensor.name}' of shape {tensor.shape} needs {count} values, "
                                     f"data has {values.size}")
        arrays[tensor.name] = values.reshape(tensor.shape)
    if offset != len(binary):
        raise ProtocolError(400, f"{len(binary) - offset} bytes follow the header that no input's "
                                 "binary_data_size accounts for")
    return arrays


def _requested_outputs(request: InferenceRequest, names: list[str]) -> list[tuple[str, bool]]:
    """(name, binary) of each output to return, in the order asked (all when none is named)."""
    all_binary = _flag(request.parameters, "binary_data_output", False)
    if request.outputs is None:
        return [(name, all_binary) for name in names]
    unknown = [o.name for o in request.outputs if o.name not in names]
    if unknown:
        raise ProtocolError(400, f"unknown output(s) {unknown}; the model has {names}")
    return [(o.name, _flag(o.parameters, "binary_data", all_binary)) for o in request.outputs]


def _flag(parameters: dict[str, Any], name: str, default: bool) -> bool:
    value = parameters.get(name, default)
    if not isinstance(value, bool):  # bool("false") would be True
        raise ProtocolError(400, f"parameter '{name}' must be true or false, got {value!r}")
    return value


def _response(model_name: str, request: InferenceRequest, results: dict[str, np.ndarray],
              wanted: list[tuple[str, bool]]) -> Response:
    outputs, blobs = [], []
    for name, binary in wanted:
        values = np.ascontiguousarray(results[name], DATATYPES["FP32"])
        entry: dict[str, Any] = {"name": name, "datatype": "FP32", "shape": list(values.shape)}
        if binary:
            entry["parameters"] = {"binary_data_size": values.nbytes}
            blobs.append(values.tobytes())
        else:
            if not np.isfinite(values).all():  # an input far outside the network's range; JSON has no NaN
                raise ProtocolError(400, f"output '{name}' holds NaN or infinite values, which JSON cannot carry "
                                         "(the input is far outside the network's range; binary outputs carry them)")
            entry["data"] = values.ravel().tolist()
        outputs.append(entry)
    document = {"model_name": model_name, "model_version": MODEL_VERSION, "outputs": outputs}
    if request.id is not None:
        document["id"] = request.id
    if not blobs:
        return JSONResponse(document)
    header = json.dumps(document, separators=(",", ":")).encode()
    return Response(header + b"".join(blobs), media_type="application/octet-stream",
                    headers={HEADER_LENGTH: str(len(header))})


# ----------------------------------------------------------------- routes
TAGS = ["open inference protocol"]
PROTOCOL_ERRORS = {status: {"description": description, "content": {"application/json": {"example": {"error": "..."}}}}
                   for status, description in [(400, "Malformed or unsupported request."),
                                               (404, "Unknown model."), (503, "The model is not loaded yet.")]}
# The model routes sit behind the service's API key, body limit and admission, which answer in the
# service's own error shape.
SERVICE_ERRORS = {**{k: ERROR_RESPONSES[k] for k in (401, 408)},
                  413: {**ERROR_RESPONSES[413], "description": "Body over the size limit."}}
#: GET /v2 and the health routes; never behind the API key (probes need them).
server_router = APIRouter(prefix="/v2", tags=TAGS)
#: The model's routes (the app puts them behind the API key where there is one).
model_router = APIRouter(prefix="/v2/models", tags=TAGS)


@server_router.get("", response_model=ServerMetadata, summary="Server metadata")
def server_metadata(request: Request) -> ServerMetadata:
    return ServerMetadata(name=request.app.title, version=request.app.version, extensions=EXTENSIONS)


@server_router.get("/health/live", response_model=Liveness, summary="The process is alive")
def server_live() -> Liveness:
    return Liveness()


@server_router.get("/health/ready", response_model=ServerReadiness, summary="The model is loaded and warm",
                   responses={503: PROTOCOL_ERRORS[503]})
def server_ready(request: Request) -> ServerReadiness:
    _runner(request)
    return ServerReadiness(ready=True)


@model_router.get("/{model_name}", response_model=ModelMetadata, summary="A model's inputs and outputs",
                  responses={**{k: PROTOCOL_ERRORS[k] for k in (404, 503)}, 401: SERVICE_ERRORS[401]})
def get_model_metadata(request: Request, model_name: str) -> ModelMetadata:
    served, runner = _model(request, model_name)
    return served.metadata(runner)


@model_router.get("/{model_name}/ready", response_model=ModelReadiness, summary="The model is ready",
                  responses={**{k: PROTOCOL_ERRORS[k] for k in (404, 503)}, 401: SERVICE_ERRORS[401]})
def model_ready(request: Request, model_name: str) -> ModelReadiness:
    _model(request, model_name)
    return ModelReadiness(name=model_name, ready=True)


@model_router.post(
    "/{model_name}/infer", summary="Run a model on input tensors", response_class=Response,
    responses={200: {"description": "JSON, or with binary outputs a JSON header of Inference-Header-Content-Length "
                                    "bytes followed by the outputs' bytes.",
                     "content": {"application/json": {}, "application/octet-stream": {}}},
               **PROTOCOL_ERRORS, **SERVICE_ERRORS,
               503: {**PROTOCOL_ERRORS[503], "description": "The model is not loaded yet, or the service is busy "
                                                           "(see Retry-After)."}},
    openapi_extra={"requestBody": {"required": True, "content": {
        "application/json": {"schema": InferenceRequest.model_json_schema()},
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"},
                                     "description": "The JSON header (Inference-Header-Content-Length bytes), then "
                                                    "the inputs' little-endian bytes in input order."}}}},
)
async def infer(request: Request, model_name: str) -> Response:
    served, runner = _model(request, model_name)
    body = await request.body()
    # Parsing a large JSON tensor takes as long as the network: a worker does it, not the event loop.
    return await run_in_worker(request, _answer, request, served, runner, body)


def _answer(request: Request, served: ServedModel, runner: GraspRunner, body: bytes) -> Response:
    header, binary = _split_body(body, request.headers.get(HEADER_LENGTH))
    parsed = _parse_request(header)
    inputs = _input_arrays(parsed, binary, served, runner, request.app.state.settings.max_pixels)
    wanted = _requested_outputs(parsed, [o.name for o in served.metadata(runner).outputs])
    return _response(served.name, parsed, served.run(request, runner, inputs, parsed.parameters), wanted)
