"""`python -m bench.realcam --model FILE`: how often the service's top grasp is physically sound on
real camera frames, with the depth checks off and on, for the whole frame (at its own and at the
automatic size) and for the ROI found around the objects; and the top-1 rectangle-metric accuracy on
real Cornell images with the checks off and on.

Everything runs through ``service.pipeline.predict_checked`` (the ONNX model through
``service.runner.GraspRunner``, the checks and the ranking exactly as POST /grasp does after decoding).

Realcam frames (``--root``, default ``$CFFGN_SAMPLE_DATA/realcam``: one folder per frame with
``rgb.png``, ``depth.tiff`` and ``camera_info.yaml``, some with ``mask.png``), six views (``VIEWS``): the
centred 224 x 224 square (roi=centre), the whole frame at its own resolution (size=native) and at
size=auto, and roi=auto (the square around the objects found in the depth, ``grasp.region``) at its
own resolution and at size=auto, which is what POST /grasp does by default with the intrinsics; and
the frame posted without its intrinsics (POST /grasp's defaults then: roi=peak, checks in pixels).
``--resample F`` first resamples every frame (and its intrinsics) as a camera of F times the
resolution would see it: what a fixed size costs on another camera.
A top grasp is *sound* when its centre is on an object (``mask.png`` where the frame has one, else at
least 5 mm above the support plane fitted to the frame), its opening is one the gripper has and
both fingers can go down beside the object (``grasp.checks``), for the camera pose (along the optical
axis) or, with ``--approach table``, for the pose from above the table (the opening on the table,
heights above it), as POST /grasp's ``approach``. With the checks on, the ranker uses
the same depth tests as this judge, so only the mask part is an independent measurement: it is
reported on its own for the frames that have masks.

Cornell (``--cornell``, default ``$CFFGN_SAMPLE_DATA/cornell-dev/01``, pcdXXXXcpos.txt images), two
windows (``CORNELL_WINDOWS``): the Cornell protocol's ROI (the 224 x 224 window centred on the mean
of the labelled centres kept inside the image, at size 224, as training evaluates), and the image
posted as it is (POST /grasp's default ROI without intrinsics, roi=peak: the window centred on the top
grasp of a first look at the image's middle, which knows nothing of the labels);
no intrinsics, so the checks are the pixel-space ones. A prediction succeeds when
``grasp.metric.grasp_success`` matches it to a labelled rectangle.

Prints Markdown tables (fractions with 95 % Wilson intervals) and, with ``--sheet FILE``, writes a
contact sheet PNG of the frames with the top grasp drawn, checks off beside checks on.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from grasp.camera import Intrinsics
from grasp.checks import APPROACHES, Gripper, check_grasp, fit_support
from grasp.constants import CROP_SIZE
from grasp.imageio import read_depth
from grasp.metric import grasp_success
from grasp.rectangle import Grasp
from grasp.rotations import ROTATION_CHOICES
from grasp.overlay import draw_grasps
from service.pipeline import CHECK_CANDIDATES, predict_checked
from service.runner import GraspRunner
from service.schemas import GraspOptions
from service.settings import DEFAULT_MODEL
from training.intervals import wilson_interval  # numpy only, no torch

# The real data lives outside the repository; the defaults follow the tests' variable.
SAMPLE_ENV = "CFFGN_SAMPLE_DATA"
REALCAM_UNDER_SAMPLES = "realcam"
CORNELL_UNDER_SAMPLES = "cornell-dev/01"
# Cornell windows: the protocol's, centred on the labels, and the service's default (the image as posted)
CORNELL_WINDOWS = ("labelled window", "posted as it is")
# view name -> POST /grasp's roi and size; WHOLE_FRAME: 0,0,width,height
WHOLE_FRAME = "whole"
# UNCALIBRATED: the frame posted without its intrinsics (POST /grasp's defaults then: roi=peak, and
# the checks in pixels), judged with them as every view is.
UNCALIBRATED = "no intrinsics"
VIEWS = {"centred square": {"roi": "centre"}, "whole frame": {"roi": WHOLE_FRAME, "size": "native"},
         "whole frame, size=auto": {"roi": WHOLE_FRAME, "size": "auto"}, "roi=auto": {"roi": "auto", "size": "native"},
         "roi=auto, size=auto": {"roi": "auto", "size": "auto"}, UNCALIBRATED: {}}
TILE = (200, 150)  # contact sheet tile, width x height (a sheet of about 2 MB)
SHEET_COLUMNS = 4  # frames per row (each frame: checks off | checks on)


@dataclass(frozen=True)
class Frame:
    name: str
    rgb: np.ndarray              # uint8 RGB
    depth: np.ndarray            # float32 metres
    intrinsics: Intrinsics
    mask: np.ndarray | None      # bool, True on objects


def resampled(frame: Frame, factor: float) -> Frame:
    """The frame as a camera of ``factor`` times the resolution would see it (intrinsics scaled;
    depth and mask by nearest neighbour, so no depth is invented)."""
    height, width = frame.depth.shape
    size = (max(1, round(width * factor)), max(1, round(height * factor)))
    mask = None if frame.mask is None else \
        cv2.resize(frame.mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
    return Frame(frame.name, cv2.resize(frame.rgb, size, interpolation=cv2.INTER_LINEAR if factor > 1 else cv2.INTER_AREA),
                 cv2.resize(frame.depth, size, interpolation=cv2.INTER_NEAREST), frame.intrinsics.scaled(factor), mask)


def read_frames(root: Path) -> list[Frame]:
    frames = []
    for folder in sorted(p for p in root.iterdir() if (p / "meta.json").is_file()):
        meta = json.loads((folder / "meta.json").read_text())
        rgb = cv2.cvtColor(cv2.imread(str(folder / "rgb.png"), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        mask_path = folder / "mask.png"
        mask = cv2.imread(str(mask_path), cv2.IMREAD_UNCHANGED) > 0 if mask_path.is_file() else None
        frames.append(Frame(folder.name, rgb, read_depth(folder / "depth.tiff"),
                            Intrinsics(meta["fx"], meta["fy"], meta["cx"], meta["cy"]), mask))
    if not frames:
        raise SystemExit(f"no frames (folders with meta.json) under {root}")
    return frames


@dataclass(frozen=True)
class Verdict:
    on_object: bool      # by the mask where there is one, else by the support plane
    by_mask: bool        # whether on_object came from the mask
    failed: tuple[str, ...]   # what makes it unsound ("no grasp", or the tests it fails); empty: sound

    @property
    def sound(self) -> bool:
        return not self.failed

    def why(self) -> str:
        return "sound" if self.sound else f"not sound ({', '.join(self.failed)})"


def judge(grasp: Grasp | None, frame: Frame, gripper: Gripper, approach: str = "camera") -> Verdict:
    """Is the top grasp physically sound? (see the module docstring; ``approach``: the pose it is
    judged for, ``grasp.checks.APPROACHES``)"""
    if grasp is None:
        return Verdict(False, frame.mask is not None, ("no grasp",))
    checks = check_grasp(grasp, frame.depth, gripper, fit_support(frame.depth), frame.intrinsics, approach=approach)
    if frame.mask is not None:
        r, c = int(round(grasp.y)), int(round(grasp.x))
        inside = 0 <= r < frame.mask.shape[0] and 0 <= c < frame.mask.shape[1]
        on_object = bool(inside and frame.mask[r, c])
    else:
        on_object = checks.on_object is True
    tests = {"on the mask" if frame.mask is not None else "on_object": on_object,
             "opening": checks.opening is True, "fingers_clear": checks.fingers_clear is True}
    failed = tuple(name for name, ok in tests.items() if not ok)
    return Verdict(on_object, frame.mask is not None, failed)


def frame_options(frame: Frame, view: str, checks: bool, rotations: int | str = 1,
                  approach: str = "camera") -> GraspOptions:
    height, width = frame.depth.shape
    window = dict(VIEWS[view])
    if window.get("roi") == WHOLE_FRAME:
        window["roi"] = f"0,0,{width},{height}"
    k = frame.intrinsics
    camera = {} if view == UNCALIBRATED else {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}
    return GraspOptions(**window, top_k=1, maps="none", checks=checks, rotations=rotations, approach=approach,
                        **camera)


def top_grasp(runner: GraspRunner, rgb, depth, options: GraspOptions, gripper: Gripper) -> tuple[Grasp | None, int]:
    result = predict_checked(runner, rgb, depth, options, gripper)
    return (result.grasps[0][0] if result.grasps else None), result.size


def candidates_passing(runner: GraspRunner, frame: Frame, view: str, gripper: Gripper,
                       rotations: int | str = 1, approach: str = "camera") -> int:
    """How many of the checked candidates pass every check (0: the checks can only fall back on Q)."""
    options = frame_options(frame, view, True, rotations, approach).model_copy(update={"top_k": CHECK_CANDIDATES})
    result = predict_checked(runner, frame.rgb, frame.depth, options, gripper)
    return sum(checks.passed for _, checks in result.grasps)


def run_realcam(runner: GraspRunner, frames: list[Frame], gripper: Gripper,
                rotations: int | str = 1, approach: str = "camera") -> tuple[dict, dict]:
    """``{(view, checks): [(grasp, verdict, network size) per frame]}`` and
    ``{view: [candidates passing every check, per frame]}``; ``approach``: the service's and the judge's."""
    results, passing = {}, {}
    for view in VIEWS:
        for checks in (False, True):
            rows = []
            for frame in frames:
                options = frame_options(frame, view, checks, rotations, approach)
                grasp, used = top_grasp(runner, frame.rgb, frame.depth, options, gripper)
                rows.append((grasp, judge(grasp, frame, gripper, approach), used))
            results[view, checks] = rows
        passing[view] = [candidates_passing(runner, frame, view, gripper, rotations, approach) for frame in frames]
    return results, passing


def cornell_roi(grasps, shape) -> str:
    """The Cornell protocol's window (the one training evaluates on), as an ROI string."""
    from training.data.torch_dataset import grasp_crop_affine  # imports torch: only for Cornell

    affine = grasp_crop_affine(grasps, shape, CROP_SIZE)
    return f"{int(-affine[0, 2])},{int(-affine[1, 2])},{CROP_SIZE},{CROP_SIZE}"


def run_cornell(runner: GraspRunner, root: Path, gripper: Gripper,
                rotations: int | str = 1) -> dict[tuple[str, bool], list[bool]]:
    """``{(window, checks): [top-1 success per image]}`` for each of ``CORNELL_WINDOWS``."""
    from training.data.cornell import CornellDataset  # reads files only, no torch

    dataset = CornellDataset(root)
    results: dict[tuple[str, bool], list[bool]] = {(w, c): [] for w in CORNELL_WINDOWS for c in (False, True)}
    for i in range(len(dataset)):
        sample = dataset[i]
        windows = {CORNELL_WINDOWS[0]: {"roi": cornell_roi(sample.grasps, sample.depth.shape), "size": CROP_SIZE},
                   CORNELL_WINDOWS[1]: {}}  # POST /grasp's own defaults
        for (window, checks), hits in results.items():
            options = GraspOptions(**windows[window], top_k=1, maps="none", checks=checks, rotations=rotations)
            grasp, _ = top_grasp(runner, sample.rgb, sample.depth, options, gripper)
            hits.append(grasp_success(grasp, sample.grasps))
    return results


def fraction(successes: int, total: int) -> str:
    low, high = wilson_interval(successes, total)
    share = successes / total if total else 0.0
    return f"{successes} / {total} | {100 * share:.1f} % | {100 * low:.1f}-{100 * high:.1f} %"


def realcam_table(results: dict, passing: dict) -> str:
    lines = ["| view (network sizes) | checks | sound top grasps | share | 95 % Wilson | centre on the mask (masked frames) "
             f"| frames where one of the {CHECK_CANDIDATES} candidates passes the checks |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for (view, checks), rows in results.items():
        sound = sum(v.sound for _, v, _ in rows)
        masked = [v for _, v, _ in rows if v.by_mask]
        on_mask = sum(v.on_object for v in masked)
        sizes = sorted({used for _, _, used in rows})
        label = f"{view} ({', '.join(map(str, sizes)) if len(sizes) <= 6 else f'{sizes[0]}-{sizes[-1]}'})"
        lines.append(f"| {label} | {'on' if checks else 'off'} | {fraction(sound, len(rows))} | "
                     f"{on_mask} / {len(masked)} | {sum(n > 0 for n in passing[view])} / {len(rows)} |")
    return "\n".join(lines)


def cornell_table(results: dict[tuple[str, bool], list[bool]]) -> str:
    lines = ["| window | checks | top-1 matches | share | 95 % Wilson |", "| --- | --- | --- | --- | --- |"]
    for (window, checks), hits in results.items():
        lines.append(f"| {window} | {'on' if checks else 'off'} | {fraction(sum(hits), len(hits))} |")
    return "\n".join(lines)


def _tile(frame: Frame, grasp: Grasp | None, verdict: Verdict, title: str) -> np.ndarray:
    drawn = draw_grasps(frame.rgb, [grasp] if grasp is not None else [])
    tile = cv2.resize(drawn, TILE, interpolation=cv2.INTER_AREA)
    colour = (60, 220, 60) if verdict.sound else (240, 60, 60)
    cv2.rectangle(tile, (0, 0), (TILE[0] - 1, TILE[1] - 1), colour, 3)
    for row, text in enumerate((frame.name.replace("single_object-", ""),
                                f"{title}: {'sound' if verdict.sound else 'not sound'}", ", ".join(verdict.failed))):
        origin = (6, 14 + 13 * row)
        cv2.putText(tile, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.36, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, text, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def contact_sheet(frames: list[Frame], results: dict, view: str) -> np.ndarray:
    """RGB sheet: per frame the top grasp with checks off, then on (green border: sound)."""
    pairs = [np.hstack([_tile(frame, *results[view, checks][i][:2], f"checks {'on' if checks else 'off'}")
                        for checks in (False, True)]) for i, frame in enumerate(frames)]
    blank = np.zeros_like(pairs[0])
    pairs += [blank] * (-len(pairs) % SHEET_COLUMNS)
    return np.vstack([np.hstack(pairs[i:i + SHEET_COLUMNS]) for i in range(0, len(pairs), SHEET_COLUMNS)])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="ONNX model (default: the shipped one)")
    parser.add_argument("--root", type=Path, help=f"realcam frames (default: ${SAMPLE_ENV}/{REALCAM_UNDER_SAMPLES})")
    parser.add_argument("--cornell", help=f"Cornell images with cpos rectangles ('' to skip; default: "
                                          f"${SAMPLE_ENV}/{CORNELL_UNDER_SAMPLES})")
    parser.add_argument("--sheet", type=Path, default=None,
                        help="contact sheet PNG to write (the shipped model's: bench/results/realcam-sheet.png); "
                             "none unless asked, so a trial model never overwrites the committed one")
    parser.add_argument("--sheet-view", choices=VIEWS, default="roi=auto, size=auto",
                        help="which view the sheet shows (default: %(default)s)")
    parser.add_argument("--threads", type=int, default=1, help="onnxruntime threads (0 = one per core)")
    parser.add_argument("--resample", type=float, default=1.0,
                        help="resample the frames by this factor first, as from a camera of another resolution "
                             "(0.25-4; default 1)")
    parser.add_argument("--rotations", choices=[*map(str, ROTATION_CHOICES), "auto"], default="auto",
                        help="average the maps over this many quarter turns of the input, or auto (POST /grasp's "
                             "rotations and its default: 4 for network inputs up to 256 x 256 pixels)")
    parser.add_argument("--approach", choices=APPROACHES, default="camera",
                        help="the pose whose opening the service's checks and this judge hold to the gripper: "
                             "about the optical axis (camera, POST /grasp's default) or down onto the table (table)")
    args = parser.parse_args(argv)
    samples = os.environ.get(SAMPLE_ENV)
    if args.root is None or args.cornell is None:
        if not samples:
            parser.error(f"give --root and --cornell, or set ${SAMPLE_ENV} to the folder that holds "
                         f"{REALCAM_UNDER_SAMPLES}/ and {CORNELL_UNDER_SAMPLES}/")
        args.root = args.root or Path(samples) / REALCAM_UNDER_SAMPLES
        args.cornell = str(Path(samples) / CORNELL_UNDER_SAMPLES) if args.cornell is None else args.cornell
    if not args.root.is_dir():
        parser.error(f"--root {args.root} is not a folder")
    if args.cornell and not Path(args.cornell).is_dir():
        parser.error(f"--cornell {args.cornell} is not a folder")
    if not 0.25 <= args.resample <= 4:
        parser.error(f"--resample must be within 0.25-4, got {args.resample}")

    runner = GraspRunner(args.model, threads=args.threads)
    runner.warm_up()
    gripper = Gripper()
    frames = [resampled(f, args.resample) if args.resample != 1 else f for f in read_frames(args.root)]
    realcam, passing = run_realcam(runner, frames, gripper, args.rotations, args.approach)
    print(f"## Real camera frames ({len(frames)}, {args.root}{f', resampled x {args.resample}' if args.resample != 1 else ''}), "
          f"model {args.model}, rotations {args.rotations}, approach {args.approach}\n")
    print(realcam_table(realcam, passing))
    unsound = [f"{frame.name}: {verdict.why()}" for frame, (_, verdict, _) in zip(frames, realcam[args.sheet_view, True])
               if not verdict.sound]
    print(f"\nNot sound with {args.sheet_view} and the checks on: {'; '.join(unsound) or 'none'}")
    if args.sheet:
        args.sheet.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.sheet), cv2.cvtColor(contact_sheet(frames, realcam, args.sheet_view), cv2.COLOR_RGB2BGR))
        print(f"\ncontact sheet: {args.sheet}")
    if args.cornell:
        print(f"\n## Cornell ({args.cornell}), top-1 rectangle metric\n")
        print(cornell_table(run_cornell(runner, Path(args.cornell), gripper, args.rotations)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
