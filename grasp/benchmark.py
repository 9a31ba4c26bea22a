"""Timings of the per-request geometry: ``python -m grasp.benchmark [--repeat N]``.

Measures ``make_input`` (with 1 % depth holes), ``decode`` and ``draw_targets`` at 224 x 224,
640 x 480 and 1024 x 1024 on seeded random data, and ``iou``; prints the median milliseconds per call.
"""
from __future__ import annotations

import argparse

import numpy as np

from grasp.timing import median_ms
from grasp.inputs import make_input
from grasp.maps import GraspMaps, decode, draw_targets
from grasp.metric import iou
from grasp.rectangle import Grasp


def _ms(fn, repeat: int) -> float:
    return median_ms(fn, repeat, warmup=1)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m grasp.benchmark", description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20, help="calls per measurement (default 20)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be >= 1")
    rng = np.random.default_rng(0)
    for h, w in ((224, 224), (480, 640), (1024, 1024)):
        rgb = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 1.0, (h, w)).astype(np.float32)
        depth[rng.random((h, w)) < 0.01] = 0.0
        maps = GraspMaps.from_array(rng.random((4, h, w), dtype=np.float32))
        grasps = [Grasp(rng.uniform(0, w), rng.uniform(0, h), rng.uniform(-1.5, 1.5), 40, 20) for _ in range(10)]
        print(f"{w}x{h}: make_input {_ms(lambda: make_input(rgb, depth), args.repeat):.1f} ms, "
              f"decode(top_k=5) {_ms(lambda: decode(maps, top_k=5), args.repeat):.1f} ms, "
              f"draw_targets(10 grasps) {_ms(lambda: draw_targets(grasps, (h, w)), args.repeat):.2f} ms")
    a, b = Grasp(50, 50, 0.3, 40, 20), Grasp(55, 52, 0.5, 38, 18)
    print(f"iou: {_ms(lambda: iou(a, b), 100 * args.repeat) * 1000:.0f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
