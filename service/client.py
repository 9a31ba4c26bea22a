"""The Python SDK of the grasp service, and `python -m service.client RGB DEPTH --url URL ...`.

    client = GraspClient("http://127.0.0.1:8000")
    grasps = client.detect(rgb, depth, camera=CameraModel.from_file("camera_info.yaml"), top_k=3)

``rgb`` is uint8 H x W x 3 in RGB order, ``depth`` float metres or uint16 (x ``depth_scale``,
default 0.001). ``camera``: a ``grasp.camera.CameraModel`` (its lens distortion is applied to the
returned camera and base poses), ``Intrinsics`` or a mapping ``CameraModel.from_mapping`` reads.
Grasps come back as the service's own ``GraspResult`` models; failures raise ``GraspServiceError``
subclasses carrying the service's error code and HTTP status. ``AsyncGraspClient`` is the same for
asyncio. The frames go as PNG and 16-bit PNG / .npy, or as raw pixels where the server takes them.
"""
from __future__ import annotations

import argparse
import io
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import cv2
import httpx
import numpy as np

from grasp.camera import CameraModel, Intrinsics, camera_pose_to_base
from grasp.checks import APPROACHES
from grasp.imageio import encode_image, encode_rgb
from grasp.rectangle import Grasp
from grasp.overlay import draw_grasps
from service.schemas import GraspResponse, GraspResult, parse_transform

API_KEY_HEADER = "X-API-Key"
DEFAULT_TIMEOUT = 30.0
# POST /grasp's roi and size, as the command-line clients (this one and `cffgn`) describe them
ROI_HELP = ("x,y,w,h in pixels; auto: the square around the objects found in the depth; peak: the 224 x 224 "
            "square centred on the top grasp of a first look at the image's middle; centre: the centred 224 x 224 "
            "square (default: auto with the intrinsics, peak without)")
SIZE_HELP = ("the ROI's longer side at the network (a multiple of 32), native (the ROI's own resolution) or auto "
             "(by the intrinsics); default with roi=auto: auto given the intrinsics, else native; otherwise 224")
PNG_FAST = (cv2.IMWRITE_PNG_COMPRESSION, 1)  # lossless either way; level 1 is several times quicker


# ----------------------------------------------------------------- errors
class GraspServiceError(RuntimeError):
    """A request failed: ``status`` (HTTP, None where no answer came), ``code`` (the service's
    ``error`` field, or ``unreachable``/``timeout``/``http_<status>``), ``detail`` (for a person)."""

    def __init__(self, status: int | None, code: str, detail: str):
        where = f"the service answered {status}" if status is not None else "no answer"
        super().__init__(f"{where}: {code}: {detail}")
        self.status = status
        self.code = code
        self.detail = detail


class ServiceUnreachable(GraspServiceError):
    """No connection to the service."""


class ServiceTimeout(GraspServiceError):
    """The service did not answer within the client's timeout."""


class RequestRejected(GraspServiceError):
    """4xx: the request is wrong (bad image, parameter, size...); sending it again will not help."""


class Unauthorized(RequestRejected):
    """401: the service needs a valid API key."""


class ServiceBusy(GraspServiceError):
    """503 / 429: not ready or overloaded; worth retrying later."""


class ServerError(GraspServiceError):
    """Another 5xx: a fault of the service."""


def error_for(status: int, body: bytes) -> GraspServiceError:
    """The typed error of an HTTP failure, from the service's ``{"error": CODE, "detail": ...}`` body."""
    try:
        message = json.loads(body)
        code, detail = str(message["error"]), str(message.get("detail", ""))
    except (ValueError, KeyError, TypeError):
        code, detail = f"http_{status}", body[:200].decode("utf-8", "replace")
    if status == 401:
        kind = Unauthorized
    elif status in (429, 503):
        kind = ServiceBusy
    elif 400 <= status < 500:
        kind = RequestRejected
    else:
        kind = ServerError
    return kind(status, code, detail)


# ----------------------------------------------------------------- building a request, reading the answer
def as_camera(camera) -> CameraModel | None:
    if camera is None or isinstance(camera, CameraModel):
        return camera
    if isinstance(camera, Intrinsics):
        return CameraModel(camera)
    if isinstance(camera, Mapping):
        return CameraModel.from_mapping(camera)
    raise TypeError(f"camera must be a CameraModel, Intrinsics or a mapping, got {type(camera).__name__}")


def checked_frames(rgb, depth) -> tuple[np.ndarray, np.ndarray]:
    rgb, depth = np.asarray(rgb), np.asarray(depth)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be uint8 H x W x 3 (RGB order), got {rgb.dtype} {rgb.shape}")
    if depth.ndim != 2 or not (depth.dtype == np.uint16 or np.issubdtype(depth.dtype, np.floating)):
        raise ValueError(f"depth must be H x W float metres or uint16, got {depth.dtype} {depth.shape}")
    if rgb.shape[:2] != depth.shape:
        raise ValueError(f"rgb is {rgb.shape[1]} x {rgb.shape[0]} but depth is {depth.shape[1]} x {depth.shape[0]}")
    return rgb, depth


def encoded_frames(rgb: np.ndarray, depth: np.ndarray) -> tuple[bytes, bytes]:
    """PNG of the colour image; 16-bit PNG (uint16 depth) or .npy float32 metres: what POST /grasp decodes."""
    rgb_png = encode_rgb(rgb, ".png", PNG_FAST)
    if depth.dtype == np.uint16:
        return rgb_png, encode_image(depth, ".png", PNG_FAST)
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(depth, dtype=np.float32))
    return rgb_png, buffer.getvalue()


def raw_frames(rgb: np.ndarray, depth: np.ndarray) -> tuple[bytes, bytes, dict]:
    """The bare pixels (row-major) and the parameters that describe them."""
    depth_encoding = "16UC1" if depth.dtype == np.uint16 else "32FC1"
    depth = depth if depth.dtype == np.uint16 else depth.astype(np.float32)
    params = {"rgb_encoding": "rgb8", "depth_encoding": depth_encoding, "width": rgb.shape[1], "height": rgb.shape[0]}
    return np.ascontiguousarray(rgb).tobytes(), np.ascontiguousarray(depth).tobytes(), params


def grasp_params(camera: CameraModel | None, roi=None, top_k: int = 1, camera_to_base=None, **params) -> dict:
    """POST /grasp's query parameters (maps left out unless asked for)."""
    query = {"top_k": top_k, "maps": "none", **params}
    if roi is not None:
        query["roi"] = roi if isinstance(roi, str) else ",".join(str(int(v)) for v in roi)
    if camera is not None:
        k = camera.intrinsics
        query.update(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy)
    if camera_to_base is not None:
        query["camera_to_base"] = (camera_to_base if isinstance(camera_to_base, str)
                                   else ",".join(repr(float(v)) for v in np.asarray(camera_to_base).ravel()))
    return {name: value for name, value in query.items() if value is not None}


def with_camera_model(response: GraspResponse, camera: CameraModel | None, camera_to_base=None) -> GraspResponse:
    """The response with each pose's position taken through ``camera``'s lens distortion.

    The service places a grasp with the pinhole intrinsics; with distortion, its pixel is undistorted
    first (``CameraModel.point``) at the same robust depth, and the base pose follows the new position.
    """
    if camera is None or not camera.distorted:
        return response
    transform = None if camera_to_base is None else parse_transform(
        camera_to_base if isinstance(camera_to_base, str) else np.asarray(camera_to_base, dtype=float).ravel())
    grasps = []
    for grasp in response.grasps:
        if grasp.camera is not None:
            position = camera.point(grasp.x, grasp.y, grasp.camera.depth)
            update = {"camera": grasp.camera.model_copy(update={"position": list(position)})}
            if camera_to_base is not None and grasp.base is not None:  # orientations stay the service's
                base_position, _ = camera_pose_to_base(position, grasp.camera.quaternion, transform)
                update["base"] = grasp.base.model_copy(update={"position": list(base_position)})
            grasp = grasp.model_copy(update=update)
        grasps.append(grasp)
    return response.model_copy(update={"grasps": grasps})


def takes_raw_frames(openapi: dict) -> bool:
    """Whether the server's POST /grasp has the ``rgb_encoding`` parameter (raw pixel uploads)."""
    operation = openapi.get("paths", {}).get("/grasp", {}).get("post", {})
    return any(p.get("name") == "rgb_encoding" for p in operation.get("parameters", []))


class _Requests:
    """What the sync and async clients share: the request for a frame pair and the reading of the answer."""

    def __init__(self, url: str, api_key: str | None, timeout: float, raw: bool | None):
        self.url = url.rstrip("/")
        self.headers = {API_KEY_HEADER: api_key} if api_key else {}
        self.timeout = timeout
        self.raw = raw  # None: ask the server once

    def build(self, rgb, depth, camera, roi, top_k, camera_to_base, params) -> tuple[dict, dict, CameraModel | None]:
        rgb, depth = checked_frames(rgb, depth)
        camera = as_camera(camera)
        if camera is not None:
            camera.check_image_size(rgb.shape[1], rgb.shape[0])
        query = grasp_params(camera, roi, top_k, camera_to_base, **params)
        if self.raw:
            rgb_bytes, depth_bytes, raw_params = raw_frames(rgb, depth)
            query.update(raw_params)
        else:
            rgb_bytes, depth_bytes = encoded_frames(rgb, depth)
        files = {"rgb": ("rgb", rgb_bytes, "application/octet-stream"),
                 "depth": ("depth", depth_bytes, "application/octet-stream")}
        return query, files, camera

    @staticmethod
    def answer(response: httpx.Response) -> GraspResponse:
        if response.status_code != 200:
            raise error_for(response.status_code, response.content)
        return GraspResponse.model_validate_json(response.content)

    def failure(self, error: httpx.HTTPError) -> GraspServiceError:
        if isinstance(error, httpx.TimeoutException):
            return ServiceTimeout(None, "timeout", f"{self.url} did not answer within {self.timeout} s")
        return ServiceUnreachable(None, "unreachable", f"cannot reach {self.url}: {error}")


class GraspClient(_Requests):
    """A blocking client of one grasp service; reuses its connection (close it, or use ``with``)."""

    def __init__(self, url: str, api_key: str | None = None, timeout: float = DEFAULT_TIMEOUT,
                 raw: bool | None = None):
        super().__init__(url, api_key, timeout, raw)
        self.http = httpx.Client(timeout=timeout, headers=self.headers)

    def _send(self, method: str, path: str, **kwargs) -> httpx.Response:
        try:
            return self.http.request(method, self.url + path, **kwargs)
        except httpx.HTTPError as error:
            raise self.failure(error) from None

    def detect_response(self, rgb, depth, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
                        **params) -> GraspResponse:
        """The whole POST /grasp answer (grasps, size, timings, model)."""
        if self.raw is None:
            spec = self._send("GET", "/openapi.json")
            self.raw = spec.status_code == 200 and takes_raw_frames(spec.json())
        query, files, camera = self.build(rgb, depth, camera, roi, top_k, camera_to_base, params)
        answer = self.answer(self._send("POST", "/grasp", params=query, files=files))
        return with_camera_model(answer, camera, camera_to_base)

    def detect(self, rgb, depth, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
               **params) -> list[GraspResult]:
        """The grasps, best first; ``params``: any other POST /grasp parameter (size, checks, gripper_...)."""
        return self.detect_response(rgb, depth, camera, roi, top_k, camera_to_base, **params).grasps

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> "GraspClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class AsyncGraspClient(_Requests):
    """``GraspClient`` for asyncio: ``await client.detect(...)``; close with ``await client.aclose()``."""

    def __init__(self, url: str, api_key: str | None = None, timeout: float = DEFAULT_TIMEOUT,
                 raw: bool | None = None):
        super().__init__(url, api_key, timeout, raw)
        self.http = httpx.AsyncClient(timeout=timeout, headers=self.headers)

    async def _send(self, method: str, path: str, **kwargs) -> httpx.Response:
        try:
            return await self.http.request(method, self.url + path, **kwargs)
        except httpx.HTTPError as error:
            raise self.failure(error) from None

    async def detect_response(self, rgb, depth, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
                              **params) -> GraspResponse:
        if self.raw is None:
            spec = await self._send("GET", "/openapi.json")
            self.raw = spec.status_code == 200 and takes_raw_frames(spec.json())
        query, files, camera = self.build(rgb, depth, camera, roi, top_k, camera_to_base, params)
        answer = self.answer(await self._send("POST", "/grasp", params=query, files=files))
        return with_camera_model(answer, camera, camera_to_base)

    async def detect(self, rgb, depth, camera=None, roi=None, top_k: int = 1, camera_to_base=None,
                     **params) -> list[GraspResult]:
        return (await self.detect_response(rgb, depth, camera, roi, top_k, camera_to_base, **params)).grasps

    async def aclose(self) -> None:
        await self.http.aclose()

    async def __aenter__(self) -> "AsyncGraspClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.aclose()


def request_grasps(url: str, rgb: bytes, depth: bytes, params: dict, api_key: str | None = None,
                   timeout: float = DEFAULT_TIMEOUT) -> dict:
    """POST /grasp with encoded image files; the decoded JSON, or a ``GraspServiceError``."""
    with GraspClient(url, api_key, timeout, raw=False) as client:
        files = {"rgb": ("rgb", rgb, "application/octet-stream"), "depth": ("depth", depth, "application/octet-stream")}
        query = {k: v for k, v in params.items() if v is not None}
        response = client._send("POST", "/grasp", params=query, files=files)
        return client.answer(response).model_dump(mode="json")


# ----------------------------------------------------------------- printing and drawing (this CLI and `cffgn predict`)
def describe(response: GraspResponse) -> str:
    """The grasps as lines for a person."""
    lines = [f"{len(response.grasps)} grasp(s) from {response.model.name} in {response.timing_ms.total:.1f} ms"]
    for rank, g in enumerate(response.grasps, 1):
        line = (f"{rank}. x={g.x:.1f} y={g.y:.1f} angle={g.angle:.3f} rad "
                f"length={g.length:.1f} px quality={g.quality:.3f}")
        if g.camera:
            line += " camera xyz=" + ",".join(f"{v:.4f}" for v in g.camera.position)
            line += f" opening={g.camera.opening:.4f} m"
        if g.table:
            line += f" on the table (tilt {g.table.tilt:.0f} deg): opening={g.table.opening:.4f} m"
        if g.base:
            line += " base xyz=" + ",".join(f"{v:.4f}" for v in g.base.position)
        if g.checks is not None:
            failed = [name for name, passed in g.checks.model_dump().items() if passed is False]
            line += " checks: " + ("passed" if not failed else "failed " + ", ".join(failed))
        lines.append(line)
    return "\n".join(lines)


def save_overlay(rgb_path: Path, response: GraspResponse, out: Path) -> None:
    """The colour file with the grasps drawn, written to ``out``; ValueError where either fails."""
    image = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)  # as the service decodes
    if image is None:
        raise ValueError(f"cannot read {rgb_path} to draw on")
    grasps = [Grasp(g.x, g.y, g.angle, g.length, g.width, g.quality) for g in response.grasps]
    drawn = draw_grasps(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), grasps)
    if not cv2.imwrite(str(out), cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR)):
        raise ValueError(f"cannot write {out}")


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m service.client",
                                     description="Send one RGB-D pair to a running grasp service and print the grasps.")
    parser.add_argument("rgb", type=Path, help="PNG or JPEG colour image")
    parser.add_argument("depth", type=Path, help="16-bit PNG, float32 TIFF (metres) or .npy depth")
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the service (default %(default)s)")
    parser.add_argument("--roi", help=ROI_HELP)
    parser.add_argument("--size", help=SIZE_HELP)
    parser.add_argument("--rotations", help="4: average the network over the ROI's four quarter turns, 1: one "
                                            "pass, auto (the service's default): 4 for inputs up to 256 x 256 pixels")
    parser.add_argument("--top-k", type=int, default=1, help="grasps to return (default 1)")
    parser.add_argument("--depth-scale", type=float, help="metres per unit of integer depth (default 0.001)")
    for name in ("fx", "fy", "cx", "cy"):
        parser.add_argument(f"--{name}", type=float, help="camera intrinsic, pixels")
    parser.add_argument("--camera-to-base", help="16 comma-separated numbers, row-major 4 x 4")
    parser.add_argument("--approach", choices=APPROACHES,
                        help="the pose the gripper checks judge (opening and fingers' depth): camera (the "
                             "service's default) or table (down onto the fitted table)")
    parser.add_argument("--no-checks", dest="checks", action="store_false",
                        help="the network's ranking alone (no depth and gripper checks)")
    parser.add_argument("--api-key", help="X-API-Key, where the service needs one")
    parser.add_argument("--save", type=Path, help="write the RGB image with the grasps drawn here")
    parser.add_argument("--json", action="store_true", help="print the whole response as JSON")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    for path in (args.rgb, args.depth):
        if not path.is_file():
            print(f"error: no such file: {path}", file=sys.stderr)
            return 2
    params = {"roi": args.roi, "size": args.size, "rotations": args.rotations, "top_k": args.top_k,
              "depth_scale": args.depth_scale,
              "fx": args.fx, "fy": args.fy, "cx": args.cx, "cy": args.cy, "camera_to_base": args.camera_to_base,
              "approach": args.approach, "checks": None if args.checks else "false", "maps": "none"}
    try:
        result = request_grasps(args.url, args.rgb.read_bytes(), args.depth.read_bytes(), params, args.api_key)
    except GraspServiceError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    response = GraspResponse.model_validate(result)
    print(json.dumps(result, indent=2) if args.json else describe(response))
    if args.save:
        try:
            save_overlay(args.rgb, response, args.save)
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 1
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
