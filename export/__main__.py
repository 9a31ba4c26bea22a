"""`python -m export --weights CKPT --out FILE.onnx` or `python -m export --arch NAME --out FILE.onnx`.

Exports a trained checkpoint (or, with --arch, a freshly initialised network of any architecture)
to one ONNX file, checks it with onnx.checker, and checks parity with PyTorch on batch 1 and 4 at
224 x 224 and 480 x 640: above 1e-4 the export fails and no file is left. --int8 adds a statically
quantised copy where that is faster on this CPU and loses at most one point of accuracy.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import torch

from export.onnx_export import PARITY_TOLERANCE, ParityError, check_parity, export_onnx, model_metadata


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m export", description=__doc__.split("\n\n")[1])
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", type=Path, help="checkpoint (<stem>.pt with <stem>.json beside it)")
    source.add_argument("--arch", help="export a freshly initialised network of this architecture")
    parser.add_argument("--out", type=Path, required=True, help="the .onnx file to write")
    parser.add_argument("--name", help="model name in the metadata (default: the output file's stem)")
    parser.add_argument("--seed", type=int, default=0, help="initialisation seed with --arch (default 0)")
    parser.add_argument("--int8", action="store_true", help="also write FILE.int8.onnx (static quantisation)")
    parser.add_argument("--calibration", action="append",
                        help="dataset root for --int8 calibration and accuracy (repeatable; 'kind:path' or path)")
    parser.add_argument("--threads", type=int, default=0, help="onnxruntime threads for the --int8 timing")
    return parser.parse_args(argv)


def load_source(args):
    """(model, arch, config, weights_sha256) from --weights or --arch."""
    from training.checkpoint import checkpoint_paths, file_sha256, load_checkpoint
    from training.model import build_model

    if args.weights is not None:
        model, config = load_checkpoint(args.weights)
        return model, config["arch"], config, file_sha256(checkpoint_paths(args.weights)[0])
    torch.manual_seed(args.seed)
    return build_model(args.arch).eval(), args.arch, None, None


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.out.suffix != ".onnx":
        print(f"error: --out must end in .onnx, got {args.out}", file=sys.stderr)
        return 2
    started = time.perf_counter()
    try:
        model, arch, config, sha = load_source(args)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    metadata = model_metadata(model, arch, args.name or args.out.stem, config, sha)
    scratch = args.out.with_name(f".{args.out.name}.partial")
    try:
        export_onnx(model, scratch, metadata)
        print(f"exported {arch} ({metadata['parameters']} parameters), weights sha256 {metadata['weights_sha256']}")
        try:
            results = check_parity(model, scratch)
        except ParityError as error:
            print(f"error: parity check failed: {error}", file=sys.stderr)
            return 1
        for result in results:
            print(f"parity {result}")
        worst = max(r.max_abs_diff for r in results)
        print(f"parity ok: largest absolute difference {worst:.2e} <= {PARITY_TOLERANCE:g}")
        os.replace(scratch, args.out)
    finally:
        scratch.unlink(missing_ok=True)
    size_mb = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size_mb:.2f} MB) in {time.perf_counter() - started:.1f} s")
    if args.int8:
        from export.quantize import quantize_report

        return quantize_report(args.out, args.calibration or [], threads=args.threads)
    return 0


if __name__ == "__main__":
    sys.exit(main())
