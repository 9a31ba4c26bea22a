"""The service's pipeline stages, in process (no HTTP): a 640 x 480 RGB PNG and a 16-bit depth PNG
through ``service.pipeline.handle_grasp`` (decode, preprocess, inference, postprocess as the
pipeline itself times them), with and without the maps in the response."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.timing import summarize, time_calls
from service.pipeline import handle_grasp
from service.runner import GraspRunner
from service.schemas import MAPS_CHOICES, STAGES, GraspOptions
from service.settings import Settings


def run_pipeline_bench(model: Path, rgb_png: bytes, depth_png: bytes, threads: int, runs: int,
                       warmup: int = 5) -> list[dict]:
    runner = GraspRunner(model, threads)
    runner.warm_up()
    max_pixels = Settings().max_pixels
    results = []
    for maps in MAPS_CHOICES:
        options = GraspOptions(maps=maps)
        stages: list[dict] = []

        def once():
            stages.append(handle_grasp(runner, rgb_png, depth_png, options, max_pixels).timing_ms.model_dump())

        wall = time_calls(once, runs, warmup, f"pipeline maps={maps}")
        timed = stages[warmup:]
        results.append({
            "maps": maps, "threads": threads, "wall": summarize(wall),
            "stages": {s: summarize([t[s] for t in timed]) for s in STAGES},
            "samples_ms": [round(v, 3) for v in wall],
        })
    return results

