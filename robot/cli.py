"""The `cffgn` command: `serve`, `predict` (the model in this process, no server) and `bag` (ROS 2 bags).

`cffgn predict` prints what POST /grasp answers (with --json, the same JSON), for one RGB-D pair or
for every pair in a folder: a colour file `<name>rgb.<png|jpg>` pairs with `<name>depth.<png|tiff|npy>`
beside it (`rgb.png` + `depth.tiff`, `0001-rgb.png` + `0001-depth.png`, in any subfolder), and
`<name>camera.<yaml|yml|json>` beside them, where present, is that frame's camera (the camera
options apply to the frames without one).
Exit status: 0 done, 1 a frame was rejected, 2 bad arguments or files.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from grasp.camera import CameraModel, Intrinsics
from grasp.checks import APPROACHES

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".png", ".tiff", ".tif", ".npy")
CAMERA_SUFFIXES = (".yaml", ".yml", ".json")


class UsageError(Exception):
    """Bad arguments or input files: printed as one line, exit status 2."""


def frame_pairs(folder: Path) -> list[tuple[Path, Path]]:
    """Every ``<name>rgb.<ext>`` under ``folder`` with its ``<name>depth.<ext>``, sorted by path."""
    pairs = []
    for rgb in sorted(folder.rglob("*")):
        stem = rgb.stem
        if rgb.suffix.lower() not in RGB_SUFFIXES or not stem.lower().endswith("rgb"):
            continue
        prefix = stem[:-3]
        depths = [rgb.with_name(prefix + name + suffix) for name in ("depth", "Depth", "DEPTH")
                  for suffix in DEPTH_SUFFIXES]
        depth = next((d for d in depths if d.is_file()), None)
        if depth is not None:
            pairs.append((rgb, depth))
    if not pairs:
        raise UsageError(f"no frame pairs in {folder}: expected <name>rgb.png (or .jpg) beside "
                         "<name>depth.png, .tiff or .npy")
    return pairs


def frame_camera(rgb: Path, default: CameraModel | None) -> CameraModel | None:
    """The camera of a folder's frame: ``<name>camera.<yaml|yml|json>`` beside ``<name>rgb.<ext>``, else ``default``."""
    prefix = rgb.stem[:-3]
    for suffix in CAMERA_SUFFIXES:
        path = rgb.with_name(prefix + "camera" + suffix)
        if path.is_file():
            try:
                return CameraModel.from_file(path)
            except ValueError as error:
                raise UsageError(f"{path}: {error}") from None
    return default


def camera_of(args) -> CameraModel | None:
    given = [name for name in ("fx", "fy", "cx", "cy") if getattr(args, name) is not None]
    if args.camera_info and given:
        raise UsageError("give either --camera-info or --fx --fy --cx --cy, not both")
    try:
        if args.camera_info:
            if not args.camera_info.is_file():
                raise UsageError(f"no such camera file: {args.camera_info}")
            return CameraModel.from_file(args.camera_info)
        if given and len(given) != 4:
            raise UsageError(f"camera intrinsics need all of --fx --fy --cx --cy; got only {', '.join(given)}")
        return CameraModel(Intrinsics(args.fx, args.fy, args.cx, args.cy)) if given else None
    except ValueError as error:
        raise UsageError(str(error)) from None


def _detector(model: Path | None):
    from robot.detect import Detector  # onnxruntime loads only for the commands that run the model
    from service.settings import Settings

    try:
        settings = Settings.from_env()
        return Detector(model, settings)
    except FileNotFoundError as error:
        raise UsageError(str(error)) from None
    except ValueError as error:
        raise UsageError(str(error)) from None
    except Exception as error:  # onnxruntime raises its own types for files that are not models
        raise UsageError(f"cannot load the model {model}: {error}".rstrip()) from None


def _overlay_path(out: Path, folder: Path, rgb: Path) -> Path:
    relative = rgb.relative_to(folder)
    target = out / relative.parent / (relative.stem[:-3] + "overlay.png")
    target.parent.mkdir(parents=True, exist_ok=True)
    return target


def predict(args) -> int:
    from service.client import describe, save_overlay
    from service.errors import ServiceError

    camera = camera_of(args)
    if args.rgb.is_dir():
        if args.depth is not None:
            raise UsageError("with a folder, give no DEPTH: pairs are found by name (see cffgn predict --help)")
        folder = args.rgb
        pairs = frame_pairs(folder)
    else:
        if args.depth is None:
            raise UsageError("give RGB and DEPTH files, or one folder of frame pairs")
        for path in (args.rgb, args.depth):
            if not path.is_file():
                raise UsageError(f"no such file: {path}")
        folder, pairs = None, [(args.rgb, args.depth)]
    detector = _detector(args.model)
    params = {"size": args.size, "rotations": args.rotations, "depth_scale": args.depth_scale,
              "checks": args.checks, "approach": args.approach,
              "maps": "float16-base64" if args.maps else "none"}
    if folder is not None:
        from tqdm import tqdm

        pairs = tqdm(pairs, desc="frames", unit="pair", file=sys.stderr)
    failed = 0
    for rgb, depth in pairs:
        try:
            frame = camera if folder is None else frame_camera(rgb, camera)
            response = detector.detect_files(rgb.read_bytes(), depth.read_bytes(), frame, args.roi, args.top_k,
                                             args.camera_to_base, **params)
        except ValueError as error:  # the parameters: the same for every frame
            raise UsageError(str(error)) from None
        except ServiceError as error:
            failed += 1
            if folder is None:
                print(f"error: {error.code}: {error.detail}", file=sys.stderr)
            else:
                print(json.dumps({"rgb": str(rgb), "depth": str(depth), "error": error.code, "detail": error.detail})
                      if args.json else f"{rgb}: error: {error.code}: {error.detail}")
            continue
        if folder is None:
            print(response.model_dump_json(indent=2) if args.json else describe(response))
        else:
            print(json.dumps({"rgb": str(rgb), "depth": str(depth), "result": response.model_dump(mode="json")})
                  if args.json else f"{rgb}:\n{describe(response)}")
        if args.overlay:
            target = args.overlay if folder is None else _overlay_path(args.overlay, folder, rgb)
            try:
                save_overlay(rgb, response, target)
            except ValueError as error:
                raise UsageError(str(error)) from None
    return 1 if failed else 0


def serve(args) -> int:
    from service.__main__ import main as serve_main

    # The service reads its settings from the environment alone; the options are shortcuts for them.
    for value, name in ((args.host, "HOST"), (args.port, "PORT"), (args.model, "CFFGN_MODEL")):
        if value is not None:
            os.environ[name] = str(value)
    return serve_main()


def bag(args) -> int:
    try:
        from robot.bag import detect_bag
    except ModuleNotFoundError as error:
        raise UsageError(f"cffgn bag needs {error.name}: pip install 'cffgn[ros]'") from None
    from robot.detect import grasp_options

    try:  # POST /grasp's bounds on a depth scale, as cffgn predict applies them
        grasp_options(None, depth_scale=args.depth_scale)
    except ValueError as error:
        raise UsageError(str(error)) from None
    if not (math.isfinite(args.tolerance_ms) and args.tolerance_ms >= 0):
        raise UsageError(f"--tolerance-ms must be a finite number, 0 or more, not {args.tolerance_ms:g}")
    if not args.input.exists():
        raise UsageError(f"no such bag: {args.input}")
    if args.output.exists():
        raise UsageError(f"{args.output} exists: cffgn bag writes a new bag")
    try:
        summary = detect_bag(args.input, args.output, _detector(args.model), color=args.color, depth=args.depth,
                             info=args.info, top_k=args.top_k, roi=args.roi, size=args.size,
                             rotations=args.rotations, approach=args.approach,
                             tolerance_s=args.tolerance_ms / 1000, depth_scale=args.depth_scale)
    except ValueError as error:
        raise UsageError(str(error)) from None
    print(summary)
    return 0


def _model_options(parser: argparse.ArgumentParser) -> None:
    from service.client import ROI_HELP, SIZE_HELP

    parser.add_argument("--model", type=Path, help="ONNX model (default: CFFGN_MODEL, else the shipped model)")
    parser.add_argument("--roi", help=ROI_HELP)
    parser.add_argument("--top-k", type=int, default=1, help="grasps per frame, best first (default 1)")
    parser.add_argument("--size", help=SIZE_HELP)
    parser.add_argument("--rotations", help="4: average the network over the ROI's four quarter turns, 1: one "
                                            "pass, auto (default): 4 for inputs up to 256 x 256 pixels")
    parser.add_argument("--approach", choices=APPROACHES, default="camera",
                        help="the pose the gripper checks judge (opening and fingers' depth): along the optical "
                             "axis (camera, default) or down along the fitted table's normal (table: for a camera "
                             "that looks obliquely down); cffgn bag also writes that pose (grasps without a fitted table "
                             "left out)")


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="cffgn", description="CFFGN grasp detection: serve it, run it on files "
                                                            "or on a ROS 2 bag.")
    commands = top.add_subparsers(dest="command", required=True, metavar="COMMAND")

    serve_parser = commands.add_parser("serve", help="the HTTP service (settings: CFFGN_* environment variables)")
    serve_parser.add_argument("--host", help="address to listen on (HOST, default 127.0.0.1)")
    serve_parser.add_argument("--port", type=int, help="port (PORT, default 8000)")
    serve_parser.add_argument("--model", type=Path, help="ONNX model (CFFGN_MODEL)")
    serve_parser.set_defaults(run=serve)

    predict_parser = commands.add_parser(
        "predict", help="grasps of RGB-D files, in this process (no server)",
        description=__doc__.split("\n\n")[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    predict_parser.add_argument("rgb", type=Path, metavar="RGB", help="PNG or JPEG colour image, or a folder of pairs")
    predict_parser.add_argument("depth", type=Path, nargs="?", metavar="DEPTH",
                                help="16-bit PNG, float32 TIFF (metres) or .npy depth, aligned to the colour image")
    for name in ("fx", "fy", "cx", "cy"):
        predict_parser.add_argument(f"--{name}", type=float, help="colour camera intrinsic, pixels")
    predict_parser.add_argument("--camera-info", type=Path, metavar="FILE",
                                help="ROS camera_info YAML/JSON, RealSense intrinsics JSON or {fx, fy, cx, cy} JSON")
    _model_options(predict_parser)
    predict_parser.add_argument("--depth-scale", type=float, help="metres per unit of integer depth (default 0.001)")
    predict_parser.add_argument("--camera-to-base", help="16 comma-separated numbers, row-major 4 x 4")
    predict_parser.add_argument("--no-checks", dest="checks", action="store_false",
                                help="the network's ranking alone (no depth and gripper checks)")
    predict_parser.add_argument("--maps", action="store_true",
                                help="put the quality, angle and width maps in the JSON (as POST /grasp does by default)")
    predict_parser.add_argument("--json", action="store_true",
                                help="POST /grasp's JSON (a folder: one line per pair, with rgb and depth)")
    predict_parser.add_argument("--overlay", type=Path, metavar="OUT",
                                help="the colour image with the grasps drawn (PNG; a folder's: a folder)")
    predict_parser.set_defaults(run=predict)

    bag_parser = commands.add_parser("bag", help="grasps for every frame pair of a ROS 2 bag, into a new bag")
    bag_parser.add_argument("input", type=Path, metavar="IN", help="ROS 2 bag folder (sqlite3 or mcap)")
    bag_parser.add_argument("output", type=Path, metavar="OUT", help="new bag: /cffgn/grasps and /cffgn/markers")
    bag_parser.add_argument("--color", required=True, help="sensor_msgs/msg/Image topic, rgb8 or bgr8")
    bag_parser.add_argument("--depth", required=True, help="sensor_msgs/msg/Image topic aligned to colour, "
                                                           "16UC1 or 32FC1")
    bag_parser.add_argument("--info", required=True, help="the colour camera's sensor_msgs/msg/CameraInfo topic")
    _model_options(bag_parser)
    bag_parser.add_argument("--tolerance-ms", type=float, default=20.0,
                            help="largest stamp difference between colour and depth (default 20)")
    bag_parser.add_argument("--depth-scale", type=float, default=0.001,
                            help="metres per unit of 16UC1 depth (default 0.001: millimetres)")
    bag_parser.set_defaults(run=bag)
    return top


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.run(args)
    except UsageError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
