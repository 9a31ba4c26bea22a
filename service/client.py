"""`python -m service.client RGB DEPTH --url URL [--fx .. --fy .. --cx .. --cy ..] [--save overlay.png]`

Sends one RGB-D pair to a running grasp service, prints the grasps, and optionally saves the
image with the grasps drawn. Standard library (urllib) plus numpy and OpenCV only.
"""
from __future__ import annotations

import argparse
import json
import sys
import urllib.error
import urllib.parse
import urllib.request
import uuid
from pathlib import Path

import cv2

from grasp.rectangle import Grasp
from grasp.overlay import draw_grasps


def multipart(files: dict[str, tuple[str, bytes]]) -> tuple[bytes, str]:
    """A multipart/form-data body and its Content-Type."""
    boundary = uuid.uuid4().hex
    chunks = []
    for field, (filename, content) in files.items():
        chunks.append(
            f'--{boundary}\r\nContent-Disposition: form-data; name="{field}"; filename="{filename}"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n".encode()
        )
        chunks.append(content)
        chunks.append(b"\r\n")
    chunks.append(f"--{boundary}--\r\n".encode())
    return b"".join(chunks), f"multipart/form-data; boundary={boundary}"


def request_grasps(url: str, rgb: bytes, depth: bytes, params: dict, api_key: str | None = None,
                   timeout: float = 60.0) -> dict:
    """POST /grasp; returns the decoded JSON response or raises RuntimeError with the server's message."""
    query = urllib.parse.urlencode({k: v for k, v in params.items() if v is not None})
    body, content_type = multipart({"rgb": ("rgb", rgb), "depth": ("depth", depth)})
    headers = {"Content-Type": content_type}
    if api_key:
        headers["X-API-Key"] = api_key
    target = url.rstrip("/") + "/grasp" + (f"?{query}" if query else "")
    request = urllib.request.Request(target, data=body, headers=headers, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            return json.loads(response.read())
    except urllib.error.HTTPError as error:
        try:
            message = json.loads(error.read())
            detail = f"{message.get('error')}: {message.get('detail')}"
        except (ValueError, AttributeError):
            detail = error.reason
        raise RuntimeError(f"the service answered {error.code}: {detail}") from None
    except (urllib.error.URLError, OSError) as error:
        raise RuntimeError(f"cannot reach {url}: {getattr(error, 'reason', error)}") from None


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m service.client", description=__doc__.split("\n\n")[1])
    parser.add_argument("rgb", type=Path, help="PNG or JPEG colour image")
    parser.add_argument("depth", type=Path, help="16-bit PNG, float32 TIFF (metres) or .npy depth")
    parser.add_argument("--url", default="http://127.0.0.1:8000", help="the service (default %(default)s)")
    parser.add_argument("--roi", help="x,y,w,h in pixels (default: the centred 224 x 224 square)")
    parser.add_argument("--size", type=int, help="the ROI's longer side at the network (multiple of 32)")
    parser.add_argument("--top-k", type=int, default=1, help="grasps to return (default 1)")
    parser.add_argument("--depth-scale", type=float, help="metres per unit of integer depth (default 0.001)")
    for name in ("fx", "fy", "cx", "cy"):
        parser.add_argument(f"--{name}", type=float, help="camera intrinsic, pixels")
    parser.add_argument("--camera-to-base", help="16 comma-separated numbers, row-major 4 x 4")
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
    params = {"roi": args.roi, "size": args.size, "top_k": args.top_k, "depth_scale": args.depth_scale,
              "fx": args.fx, "fy": args.fy, "cx": args.cx, "cy": args.cy, "camera_to_base": args.camera_to_base,
              "maps": "none"}
    try:
        result = request_grasps(args.url, args.rgb.read_bytes(), args.depth.read_bytes(), params, args.api_key)
    except RuntimeError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{len(result['grasps'])} grasp(s) from {result['model']['name']} "
              f"in {result['timing_ms']['total']:.1f} ms")
        for rank, g in enumerate(result["grasps"], 1):
            line = (f"{rank}. x={g['x']:.1f} y={g['y']:.1f} angle={g['angle']:.3f} rad "
                    f"length={g['length']:.1f} px quality={g['quality']:.3f}")
            if g.get("camera"):
                line += " camera xyz=" + ",".join(f"{v:.4f}" for v in g["camera"]["position"])
            if g.get("base"):
                line += " base xyz=" + ",".join(f"{v:.4f}" for v in g["base"]["position"])
            print(line)
    if args.save:
        image = cv2.imread(str(args.rgb), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)  # as the service decodes
        if image is None:
            print(f"error: cannot read {args.rgb} to draw on", file=sys.stderr)
            return 1
        grasps = [Grasp(g["x"], g["y"], g["angle"], g["length"], g["width"], g["quality"]) for g in result["grasps"]]
        drawn = draw_grasps(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), grasps)
        if not cv2.imwrite(str(args.save), cv2.cvtColor(drawn, cv2.COLOR_RGB2BGR)):
            print(f"error: cannot write {args.save}", file=sys.stderr)
            return 1
        print(f"saved {args.save}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
