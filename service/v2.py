"""The Open Inference Protocol (KServe v2, Triton's HTTP/REST API) over the loaded ONNX model.

One model, ``cffgn``: input ``rgbd`` FP32 ``[N, 4, H, W]`` (the network input that
``grasp.inputs.make_input`` builds; H and W multiples of 32), outputs ``q``, ``cos2``, ``sin2``,
``width`` FP32 ``[N, 1, H, W]``, exactly what onnxruntime gives for the same file. Tensors come as
JSON (``data``, row-major) or with the binary tensor extension: the body is a JSON header of
``Inference-Header-Content-Length`` bytes followed by the inputs' little-endian bytes in input
order; outputs asked for with ``"binary_data": true`` (or all, with the request parameter
``binary_data_output``) come back the same way. Errors are ``{"error": MESSAGE}``, as the protocol
says, with 400 for a bad request, 404 for an unknown model and 503 while the model loads.
"""
from __future__ import annotations

import json
import math
from typing import Annotated, Any, Literal

import anyio
import numpy as np
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from grasp.constants import CHANNELS, SIZE_MULTIPLE
from grasp.maps import MAP_NAMES
from service.runner import GraspRunner

MODEL_NAME = "cffgn"
MODEL_VERSION = "1"
PLATFORM = "onnxruntime_onnx"  # what Triton calls an ONNX model run by onnxruntime
HEADER_LENGTH = "Inference-Header-Content-Length"
EXTENSIONS = ["binary_tensor_data"]
DATATYPE = "FP32"  # the only tensor type the network takes and gives
WIRE_DTYPE = np.dtype("<f4")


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


class ModelReadiness(BaseModel):
    name: str = MODEL_NAME
    ready: bool


# ----------------------------------------------------------------- helpers
def _runner(request: Request, model_name: str | None = None) -> GraspRunner:
    if model_name is not None and model_name != MODEL_NAME:
        raise ProtocolError(404, f"unknown model '{model_name}' (this server has '{MODEL_NAME}')")
    runner = getattr(request.app.state, "runner", None)
    if runner is None or not runner.warm:
        raise ProtocolError(503, f"model '{MODEL_NAME}' is not loaded yet")
    return runner


def _dims(shape) -> list[int]:
    return [d if isinstance(d, int) else -1 for d in shape]


def model_metadata(runner: GraspRunner) -> ModelMetadata:
    spatial = _dims(runner.session.get_inputs()[0].shape)
    output = [spatial[0], 1, *spatial[2:]]
    return ModelMetadata(
        name=MODEL_NAME, versions=[MODEL_VERSION], platform=PLATFORM,
        inputs=[TensorMetadata(name=runner.input_name, datatype=DATATYPE, shape=spatial)],
        outputs=[TensorMetadata(name=name, datatype=DATATYPE, shape=output) for name in MAP_NAMES],
    )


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
        problems = "; ".join(f"{'.'.join(str(p) for p in e['loc']) or 'body'}: {e['msg']}" for e in error.errors())
        raise ProtocolError(400, f"invalid inference request: {problems}") from None


def _check_shape(shape: list[int], runner: GraspRunner, max_pixels: int) -> None:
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
    if batch * height * width > max_pixels:
        raise ProtocolError(400, f"{batch} x {height} x {width} pixels is over the limit of {max_pixels} pixels")


def _input_tensor(request: InferenceRequest, binary: memoryview, runner: GraspRunner, max_pixels: int) -> np.ndarray:
    """The one input, checked (name, type, shape, byte count) before its data is read."""
    if len(request.inputs) != 1 or request.inputs[0].name != runner.input_name:
        raise ProtocolError(400, f"expected exactly one input '{runner.input_name}', got "
                                 f"{[i.name for i in request.inputs]}")
    tensor = request.inputs[0]
    if tensor.datatype != DATATYPE:
        raise ProtocolError(400, f"input '{tensor.name}' must be {DATATYPE}, got {tensor.datatype}")
    _check_shape(tensor.shape, runner, max_pixels)
    count = math.prod(tensor.shape)
    size = tensor.parameters.get("binary_data_size")
    if size is not None:
        if tensor.data is not None:
            raise ProtocolError(400, f"input '{tensor.name}' has both binary_data_size and data")
        expected = count * WIRE_DTYPE.itemsize
        if size != expected or len(binary) != expected:
            raise ProtocolError(400, f"input '{tensor.name}' of shape {tensor.shape} is {expected} bytes of {DATATYPE}; "
                                     f"binary_data_size says {size} and {len(binary)} bytes follow the header")
        return np.frombuffer(binary, WIRE_DTYPE).reshape(tensor.shape)
    if len(binary):
        raise ProtocolError(400, f"{len(binary)} bytes follow the header but no input has a binary_data_size")
    if tensor.data is None:
        raise ProtocolError(400, f"input '{tensor.name}' has neither data nor binary_data_size")
    try:
        values = np.asarray(tensor.data, np.float32)
    except (TypeError, ValueError):
        raise ProtocolError(400, f"input '{tensor.name}': data must be numbers") from None
    if values.size != count:
        raise ProtocolError(400, f"input '{tensor.name}' of shape {tensor.shape} needs {count} values, "
                                 f"data has {values.size}")
    return values.reshape(tensor.shape)


def _requested_outputs(request: InferenceRequest) -> list[tuple[str, bool]]:
    """(name, binary) of each output to return, in the order asked (all four when none is named)."""
    all_binary = bool(request.parameters.get("binary_data_output", False))
    if request.outputs is None:
        return [(name, all_binary) for name in MAP_NAMES]
    unknown = [o.name for o in request.outputs if o.name not in MAP_NAMES]
    if unknown:
        raise ProtocolError(400, f"unknown output(s) {unknown}; the model has {list(MAP_NAMES)}")
    return [(o.name, bool(o.parameters.get("binary_data", all_binary))) for o in request.outputs]


def _response(request: InferenceRequest, results: dict[str, np.ndarray], wanted: list[tuple[str, bool]]) -> Response:
    outputs, blobs = [], []
    for name, binary in wanted:
        values = np.ascontiguousarray(results[name], WIRE_DTYPE)
        entry: dict[str, Any] = {"name": name, "datatype": DATATYPE, "shape": list(values.shape)}
        if binary:
            entry["parameters"] = {"binary_data_size": values.nbytes}
            blobs.append(values.tobytes())
        else:
            entry["data"] = values.ravel().tolist()
        outputs.append(entry)
    document = {"model_name": MODEL_NAME, "model_version": MODEL_VERSION, "outputs": outputs}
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


@server_router.get("/health/ready", response_model=ModelReadiness, summary="The model is loaded and warm",
                   responses={503: PROTOCOL_ERRORS[503]})
def server_ready(request: Request) -> ModelReadiness:
    _runner(request)
    return ModelReadiness(ready=True)


@model_router.get("/{model_name}", response_model=ModelMetadata, summary="The model's inputs and outputs",
                  responses={k: PROTOCOL_ERRORS[k] for k in (404, 503)})
def get_model_metadata(request: Request, model_name: str) -> ModelMetadata:
    return model_metadata(_runner(request, model_name))


@model_router.get("/{model_name}/ready", response_model=ModelReadiness, summary="The model is ready",
                  responses={k: PROTOCOL_ERRORS[k] for k in (404, 503)})
def model_ready(request: Request, model_name: str) -> ModelReadiness:
    _runner(request, model_name)
    return ModelReadiness(ready=True)


@model_router.post(
    "/{model_name}/infer", summary="Run the network on a batch of input tensors", response_class=Response,
    responses={200: {"description": "JSON, or with binary outputs a JSON header of Inference-Header-Content-Length "
                                    "bytes followed by the outputs' bytes.",
                     "content": {"application/json": {}, "application/octet-stream": {}}},
               **PROTOCOL_ERRORS},
    openapi_extra={"requestBody": {"required": True, "content": {
        "application/json": {"schema": InferenceRequest.model_json_schema()},
        "application/octet-stream": {"schema": {"type": "string", "format": "binary"},
                                     "description": "The JSON header (Inference-Header-Content-Length bytes), then "
                                                    "the inputs' little-endian bytes in input order."}}}},
)
async def infer(request: Request, model_name: str) -> Response:
    runner = _runner(request, model_name)
    header, binary = _split_body(await request.body(), request.headers.get(HEADER_LENGTH))
    parsed = _parse_request(header)
    batch = _input_tensor(parsed, binary, runner, request.app.state.settings.max_pixels)
    wanted = _requested_outputs(parsed)
    results = await anyio.to_thread.run_sync(runner.run_batch, batch, limiter=request.app.state.limiter)
    return _response(parsed, results, wanted)
