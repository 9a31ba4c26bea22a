"""The service's pipeline stages, in process (no HTTP): the 640 x 480 scene as each kind of upload
(PNG + 16-bit PNG depth, JPEG + 16-bit PNG depth, raw rgb8 + 16UC1 frames) through
``service.pipeline.handle_grasp`` (decode, preprocess, inference, postprocess as the pipeline
itself times them), with and without the maps in the response and the depth checks, with the
four test-time rotations (``rotations=4``), with the ROI found around the objects
(``roi=auto&size=native``), and as a camera frame (z-depth) with its intrinsics at POST /grasp's
defaults (``roi=auto&size=auto``, ``rotations=auto``)."""
from __future__ import annotations

import os
from pathlib import Path

from bench.server import cpu_and_faults
from grasp.timing import summarize, time_calls
from service.pipeline import handle_grasp
from service.runner import GraspRunner
from service.schemas import MAPS_ENCODING, STAGES, GraspOptions
from service.settings import Settings

# (upload kind, maps, checks, rotations, roi) of each row: the PNG pair as before, then the faster
# uploads, all on the centred 224 x 224 square at size 224; roi=auto at the box's own resolution; the
# last two at POST /grasp's defaults (roi None): without intrinsics roi=peak (a first look, then the
# window around its grasp) and rotations=auto, and a z-depth frame with its intrinsics, which gets
# roi=auto&size=auto and rotations=auto.
ROWS = (("png+png16", "none", True, 1, "centre"), ("png+png16", MAPS_ENCODING, True, 1, "centre"),
        ("jpeg+png16", "none", True, 1, "centre"), ("raw", "none", True, 1, "centre"),
        ("raw", "none", False, 1, "centre"), ("raw", "none", True, 4, "centre"), ("raw", "none", True, 1, "auto"),
        ("raw", "none", True, "auto", None), ("raw+camera", "none", True, "auto", None))


def run_pipeline_bench(model: Path, parts: dict[str, tuple[bytes, bytes, dict]], threads: int, runs: int,
                       warmup: int = 5) -> list[dict]:
    """``parts``: the scene as each kind of upload (``bench.scene.request_parts``)."""
    runner = GraspRunner(model, threads)
    runner.warm_up()
    max_pixels = Settings().max_pixels
    results = []
    for kind, maps, checks, rotations, roi in ROWS:
        rgb, depth, params = parts[kind]
        where = {"roi": roi, "size": "native"} if roi == "auto" else {"roi": roi} if roi else {}
        options = GraspOptions(maps=maps, checks=checks, rotations=rotations, **where, **params)
        stages: list[dict] = []
        last = {}  # the latest answer only (with the maps each holds four 224 x 224 float16 maps in base64)

        def once():
            last["answer"] = handle_grasp(runner, rgb, depth, options, max_pixels)
            stages.append(last["answer"].timing_ms.model_dump())

        _, faults = cpu_and_faults(os.getpid())
        wall = time_calls(once, runs, warmup, f"pipeline {kind} maps={maps} checks={checks} rotations={rotations} "
                                              f"roi={roi or 'default'}")
        # Fresh pages this process faulted in per call (warm-up calls counted): heap reuse, not timing.
        faults = (cpu_and_faults(os.getpid())[1] - faults) / (runs + warmup)
        timed = stages[warmup:]
        answer = last["answer"]  # what ran: rotations=auto and the defaults resolved
        results.append({
            "input": kind, "maps": maps, "checks": checks, "rotations": answer.rotations,
            "roi": roi or ("auto (default with intrinsics)" if options.has_intrinsics else "peak (default)"),
            "network_size": answer.size,
            "threads": threads,
            "wall": summarize(wall),
            "stages": {s: summarize([t[s] for t in timed]) for s in STAGES},
            "page_faults": faults,
            "samples_ms": [round(v, 3) for v in wall],
        })
    return results
