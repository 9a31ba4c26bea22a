"""The FastAPI app: thin routes over the pipeline; ``create_app(settings)`` builds one.

The model runner is loaded and warmed up once by the lifespan and kept in ``app.state``; routes
get it (and the settings) through ``Depends``. Every failure a client can cause is a JSON
``{"error": CODE, "detail": MESSAGE}`` with a 4xx status.
"""
from __future__ import annotations

import base64
import binascii
import json
import secrets
import time
from contextlib import asynccontextmanager
from typing import Annotated

import anyio
from fastapi import APIRouter, Depends, FastAPI, Query, Request, Security
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import APIKeyHeader
from fastapi.staticfiles import StaticFiles
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from grasp.imageio import encode_rgb
from grasp.rectangle import Grasp
from service.errors import ServiceError, bad_request, unprocessable, unsupported, validation_message
from grasp.overlay import draw_grasps
from service.limits import SECURITY_HEADERS, AdmissionMiddleware, BodyLimitMiddleware, SecurityHeadersMiddleware
from service.metrics import Metrics, MetricsMiddleware
from service.multipart import MultipartError, file_parts
from service.pipeline import decode_images, grasp_response, handle_grasp
from service.runner import GraspRunner, PredictionError
from service.schemas import (ERROR_RESPONSES, GraspJSONRequest, GraspOptions, GraspParameters, GraspResponse,
                             Health, ModelDetails, Readiness)
from service.settings import REPO_ROOT, Settings
from service.v2 import ProtocolError, model_router, protocol_error_response, server_router
from service.workers import MemoryKeeper, run_in_worker

API_KEY_HEADER = "X-API-Key"
STATIC_DIR = REPO_ROOT / "service" / "static"  # the page at GET / (plain HTML + JS, no build step)
IMAGE_PARTS = ("rgb", "depth")
GRASP_REQUEST_BODY = {
    "required": True,
    "content": {
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": list(IMAGE_PARTS),
                "properties": {
                    "rgb": {"type": "string", "format": "binary",
                            "description": "PNG or JPEG, 8-bit, 3 channels; or the raw pixels with rgb_encoding."},
                    "depth": {"type": "string", "format": "binary",
                              "description": "16-bit PNG, float32 TIFF (metres) or .npy (float32 metres / uint16); "
                                             "or the raw pixels with depth_encoding."},
                },
            },
        },
        "application/json": {"schema": GraspJSONRequest.model_json_schema()},
    },
}


def holds_upload(path: str) -> bool:
    """The routes whose requests hold an upload and a worker: what admission counts."""
    return path in ("/grasp", "/grasp/overlay") or (path.startswith("/v2/models/") and path.endswith("/infer"))


def error_response(status: int, code: str, detail: str, headers: dict | None = None) -> JSONResponse:
    return JSONResponse({"error": code, "detail": detail}, status_code=status, headers=headers)


# ----------------------------------------------------------------- dependencies
# Coroutines although they never wait: FastAPI runs a plain function dependency in a worker thread,
# a thread hop for each of them on every request.
async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_runner(request: Request) -> GraspRunner:
    runner = getattr(request.app.state, "runner", None)
    if runner is None or not runner.warm:
        raise ServiceError(503, "not_ready", "the model is not loaded yet")
    return runner


api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False,
                              description="Needed only when the service runs with CFFGN_API_KEY set.")


async def require_api_key(settings: Annotated[Settings, Depends(get_settings)],
                          key: Annotated[str | None, Security(api_key_header)] = None) -> None:
    if settings.api_key and not (key and secrets.compare_digest(key.encode(), settings.api_key.encode())):
        raise ServiceError(401, "unauthorized", f"a valid {API_KEY_HEADER} header is required")


# ----------------------------------------------------------------- reading the request
async def _multipart_images(request: Request) -> tuple[bytes, bytes]:
    try:
        parts = await file_parts(request.stream(), request.headers["content-type"], max_files=len(IMAGE_PARTS),
                                 max_fields=16)
    except MultipartError as error:
        raise bad_request("invalid_multipart", f"the multipart body cannot be parsed: {error}") from None
    misplaced = sorted(name for name, content in parts.items() if content is None and name in GraspParameters.model_fields)
    if misplaced:  # curl -F top_k=3 would otherwise be ignored without a word
        raise bad_request("misplaced_parameter", f"multipart field(s) {', '.join(misplaced)}: the parameters of a "
                                                 "multipart request go in the query string")
    images = []
    for part in IMAGE_PARTS:
        if part not in parts:
            raise bad_request("missing_part", f"multipart part '{part}' is missing (send files 'rgb' and 'depth')")
        if parts[part] is None:
            raise bad_request("missing_part", f"multipart part '{part}' must be a file, not a text field")
        images.append(parts[part])
    return images[0], images[1]


def _base64(value: str, part: str) -> bytes:
    if value.startswith("data:") and "," in value:  # tolerate a data URL
        value = value.split(",", 1)[1]
    try:  # whitespace dropped first: the base64 command wraps its output at 76 columns
        return base64.b64decode("".join(value.split()), validate=True)
    except (binascii.Error, ValueError):
        raise bad_request("invalid_base64", f"'{part}' is not valid base64") from None


async def _json_request(request: Request, query: GraspParameters) -> tuple[bytes, bytes, GraspOptions]:
    try:
        document = json.loads(await request.body())
    # ValueError also covers an integer over Python's digit limit, not only malformed JSON.
    except (ValueError, RecursionError) as error:
        raise bad_request("invalid_json", f"the body is not valid JSON: {error}") from None
    if not isinstance(document, dict):
        raise bad_request("invalid_json", "the JSON body must be an object with fields 'rgb' and 'depth'")
    missing = [part for part in IMAGE_PARTS if part not in document]
    if missing:
        raise bad_request("missing_part", f"JSON field(s) {', '.join(missing)} missing (base64 of the images)")
    parsed = _complete(query, GraspJSONRequest, document)  # the query string may hold parameters too
    return _base64(parsed.rgb, "rgb"), _base64(parsed.depth, "depth"), parsed


def _complete(query: GraspParameters, model: type[GraspOptions] = GraspOptions, body: dict | None = None):
    """The query's parameters, with the JSON body's fields over them, checked whole (the rules between
    parameters included)."""
    try:
        return model.model_validate({**query.model_dump(exclude_unset=True), **(body or {})})
    except ValidationError as error:
        raise unprocessable("invalid_parameter", validation_message(error.errors())) from None


async def _grasp_inputs(request: Request, query: GraspParameters) -> tuple[bytes, bytes, GraspOptions]:
    """The two images and the parameters of a /grasp-style request, multipart or JSON."""
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    try:
        if content_type == "multipart/form-data":
            options = _complete(query)  # before the body is read: a bad request costs no upload
            rgb, depth = await _multipart_images(request)
            return rgb, depth, options
        if content_type == "application/json":
            return await _json_request(request, query)
        raise unsupported("unsupported_media_type",
                          f"Content-Type must be multipart/form-data or application/json, got '{content_type}'")
    except ClientDisconnect:
        raise bad_request("client_disconnected", "the request body ended early") from None


def _overlay_png(runner: GraspRunner, rgb_bytes: bytes, depth_bytes: bytes, options: GraspOptions,
                 settings: Settings) -> bytes:
    """The colour image with the grasps of one /grasp request drawn on it, as PNG bytes."""
    start = time.perf_counter()
    rgb, depth = decode_images(rgb_bytes, depth_bytes, options, settings.max_pixels)
    result = grasp_response(runner, rgb, depth, options.model_copy(update={"maps": "none"}), settings.gripper, start)
    grasps = [Grasp(g.x, g.y, g.angle, g.length, g.width, g.quality) for g in result.grasps]
    return encode_rgb(draw_grasps(rgb, grasps))


# ----------------------------------------------------------------- routes
router = APIRouter()


@router.get("/", include_in_schema=False)
def page() -> FileResponse:
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")


@router.head("/health", include_in_schema=False)  # probes and load balancers that check with HEAD
@router.get("/health", response_model=Health, tags=["operations"], summary="The process is alive")
def health() -> Health:
    return Health()


@router.get("/ready", response_model=Readiness, tags=["operations"], summary="The model is loaded and warm",
            responses={503: {"model": Readiness, "description": "Not ready yet."}})
def ready(request: Request):
    runner = getattr(request.app.state, "runner", None)
    if runner is None or not runner.warm:
        return JSONResponse(Readiness(ready=False).model_dump(), status_code=503)
    return Readiness(ready=True, model=runner.info.name)


@router.get("/metrics", tags=["operations"], summary="Prometheus metrics",
            response_class=Response, responses={200: {"content": {"text/plain": {}}}})
def metrics(request: Request) -> Response:
    store: Metrics = request.app.state.metrics
    return Response(store.render(), media_type=store.content_type)


@router.get("/model", response_model=ModelDetails, tags=["model"], summary="The loaded ONNX model and its metadata",
            dependencies=[Depends(require_api_key)], responses={k: ERROR_RESPONSES[k] for k in (401, 503)})
def model(runner: Annotated[GraspRunner, Depends(get_runner)]) -> ModelDetails:
    info = runner.info
    return ModelDetails(name=info.name, version=info.version, sha256=info.sha256, metadata=info.metadata,
                        inputs=info.inputs, outputs=info.outputs)


@router.post("/grasp", response_model=GraspResponse, tags=["grasp"], summary="Detect grasps in an RGB-D image",
             dependencies=[Depends(require_api_key)], responses=ERROR_RESPONSES,
             openapi_extra={"requestBody": GRASP_REQUEST_BODY})
async def grasp(request: Request, query: Annotated[GraspParameters, Query()],
                runner: Annotated[GraspRunner, Depends(get_runner)],
                settings: Annotated[Settings, Depends(get_settings)]) -> GraspResponse:
    """Send `rgb` and `depth` as multipart files (parameters in the query string), or as base64
    fields of a JSON body (parameters as fields). Pixel values come back in the image as sent."""
    rgb, depth, options = await _grasp_inputs(request, query)
    response = await run_in_worker(request, handle_grasp, runner, rgb, depth, options, settings.max_pixels,
                                   settings.gripper)
    request.app.state.metrics.observe_grasp(response.timing_ms.model_dump(), len(response.grasps))
    return response


@router.post("/grasp/overlay", tags=["grasp"], summary="The grasps drawn on the colour image, as PNG",
             dependencies=[Depends(require_api_key)], response_class=Response,
             responses={200: {"content": {"image/png": {}}, "description": "The RGB image with the grasps drawn."},
                        **ERROR_RESPONSES},
             openapi_extra={"requestBody": GRASP_REQUEST_BODY})
async def grasp_overlay(request: Request, query: Annotated[GraspParameters, Query()],
                        runner: Annotated[GraspRunner, Depends(get_runner)],
                        settings: Annotated[Settings, Depends(get_settings)]) -> Response:
    """The same inputs as POST /grasp; the answer is the colour image with the top `top_k` grasps
    drawn (opening sides green, jaws red, the best one's centre yellow)."""
    rgb, depth, options = await _grasp_inputs(request, query)
    png = await run_in_worker(request, _overlay_png, runner, rgb, depth, options, settings)
    return Response(png, media_type="image/png")


# ----------------------------------------------------------------- the app
def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(ServiceError)
    async def service_error(request: Request, error: ServiceError):
        headers = {"WWW-Authenticate": API_KEY_HEADER} if error.status == 401 else None
        return error_response(error.status, error.code, error.detail, headers)

    @app.exception_handler(ProtocolError)
    async def protocol_error(request: Request, error: ProtocolError):
        return protocol_error_response(error)

    @app.exception_handler(PredictionError)
    async def prediction_error(request: Request, error: PredictionError):
        return error_response(422, error.code, error.detail)

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, error: RequestValidationError):
        return error_response(422, "invalid_parameter", validation_message(error.errors()))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, error: StarletteHTTPException):
        code = {404: "not_found", 405: "method_not_allowed"}.get(error.status_code, f"http_{error.status_code}")
        return error_response(error.status_code, code, str(error.detail), getattr(error, "headers", None))

    @app.exception_handler(Exception)
    async def unexpected_error(request: Request, error: Exception):
        # A bug of ours, never a client's fault; still JSON, and without the traceback. Starlette
        # answers it outside every middleware, so the security headers are added here.
        return error_response(500, "internal_error", f"unexpected {type(error).__name__}",
                              {name.decode(): value.decode() for name, value in SECURITY_HEADERS})


def _document_optional_api_key(app: FastAPI) -> None:
    """The key is needed only where CFFGN_API_KEY is set: say so in OpenAPI (an empty alternative)."""
    generate = app.openapi

    def openapi() -> dict:
        schema = generate()  # FastAPI caches it; adding the alternative once is enough
        for operations in schema.get("paths", {}).values():
            for operation in operations.values():
                security = operation.get("security")
                if security and {} not in security:
                    operation["security"] = [{}, *security]
        return schema

    app.openapi = openapi


def create_app(settings: Settings | None = None, runner: GraspRunner | None = None) -> FastAPI:
    """The service; ``runner`` lets a caller share an already loaded model (tests, several apps)."""
    settings = settings or Settings.from_env()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        app.state.limiter = anyio.CapacityLimiter(settings.workers)
        if app.state.runner is None:
            loaded = await anyio.to_thread.run_sync(GraspRunner, settings.model_path, settings.threads)
            await anyio.to_thread.run_sync(loaded.warm_up)
            app.state.runner = loaded
        elif not app.state.runner.warm:
            await anyio.to_thread.run_sync(app.state.runner.warm_up)
        app.state.memory.settle()
        yield

    app = FastAPI(
        title="CFFGN grasp service",
        version="1.0.0",
        summary="Planar grasp detection from RGB-D images (CFFGN, Li & Zheng, Sensors 2024), on CPU.",
        lifespan=lifespan,
        # No Swagger UI or ReDoc: FastAPI loads them from a CDN, which an offline edge PC cannot reach;
        # /openapi.json is the reference. No slash redirects: Starlette builds them from the client's Host.
        docs_url=None,
        redoc_url=None,
        redirect_slashes=False,
    )
    app.state.settings = settings
    app.state.runner = runner
    app.state.metrics = Metrics()
    app.state.memory = MemoryKeeper(settings.memory_slack_mib << 20, on_trim=app.state.metrics.memory_trims.inc)
    app.state.metrics.resident.set_function(app.state.memory.resident_now)
    app.include_router(router)
    app.include_router(server_router)
    app.include_router(model_router, dependencies=[Depends(require_api_key)])
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    _install_error_handlers(app)
    _document_optional_api_key(app)
    # Added last = outermost: metrics and the security headers see every answer, the body limit and
    # its timeout run before anything reads, admission refuses work beyond the memory budget.
    app.add_middleware(AdmissionMiddleware, capacity=settings.workers + settings.queue, admits=holds_upload)
    app.add_middleware(BodyLimitMiddleware, max_body_bytes=settings.max_body_bytes, read_timeout=settings.read_timeout)
    app.add_middleware(SecurityHeadersMiddleware)
    app.add_middleware(MetricsMiddleware, metrics=app.state.metrics, known_paths=lambda: app.openapi()["paths"])
    return app
