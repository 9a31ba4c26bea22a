"""``python -m training.synthetic --out DIR --n N --seed S [--format cornell|jacquard] ...``"""
from __future__ import annotations

import argparse
import os
import sys

from tqdm import tqdm

from training.synthetic.dataset import FORMATS, generate_dataset


def _int_at_least(minimum: int):
    """An argparse type: a whole number of at least `minimum`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def _number_from_zero(high: float, *, high_allowed: bool):
    """An argparse type: a number from 0 to `high` (`high` itself only if `high_allowed`), refused before
    any scene is made rather than by the generator once the progress bar runs."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (0 <= value <= high if high_allowed else 0 <= value < high):  # NaN fails both
            raise argparse.ArgumentTypeError(f"must be in [0, {high:g}{']' if high_allowed else ')'}, got {text}")
        return value

    return parse


_positive_int = _int_at_least(1)
_seed = _int_at_least(0)
_share = _number_from_zero(1.0, high_allowed=True)
_end_margin = _number_from_zero(0.5, high_allowed=False)  # a margin of half the length from each end leaves nothing


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.synthetic",
                                description="Synthetic RGB-D tabletop scenes with ground-truth grasps, "
                                            "in Cornell's or Jacquard's file layout.")
    p.add_argument("--out", required=True, help="output folder (created; existing scenes are overwritten)")
    p.add_argument("--n", type=_positive_int, required=True, help="number of scenes")
    p.add_argument("--seed", type=_seed, default=0, help="dataset seed; scene i uses (seed, i) (default 0)")
    p.add_argument("--format", choices=FORMATS, default="cornell", help="file layout (default cornell)")
    p.add_argument("--objects-min", type=_positive_int, default=1, help="fewest objects per scene (default 1)")
    p.add_argument("--objects-max", type=_positive_int, default=4, help="most objects per scene (default 4, at most 12)")
    p.add_argument("--end-margin", type=_end_margin, default=0.0, metavar="FRACTION",
                   help="no label within this fraction of an elongated part's length from its ends, "
                        "as annotators grasp (default 0: labels anywhere)")
    p.add_argument("--coloured-tables", type=_share, default=0.0, metavar="SHARE",
                   help="share of scenes whose table is one saturated colour, like a coloured foam board (default 0)")
    p.add_argument("--level-surround", type=_share, default=0.0, metavar="SHARE",
                   help="share of scenes with a smaller table and clutter of many colours level with it beyond "
                        "its edge: an edge in the colour alone (default 0: a floor well below the table)")
    p.add_argument("--large-boxes", type=_share, default=0.0, metavar="SHARE",
                   help="share of boxes drawn as packaged goods (a cereal or popcorn box: sides 12-30, 7-20 and "
                        "3-8 cm, any of them up) instead of small flat ones (default 0)")
    p.add_argument("--contact-sheet", metavar="PATH", help="also write a PNG of the first scenes beside their grasps")
    p.add_argument("--workers", type=_positive_int, default=max(1, min(8, os.cpu_count() or 1)),
                   help="processes (default: the CPU count, at most 8); output does not depend on it")
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.objects_min > args.objects_max:
        parser.error(f"--objects-min ({args.objects_min}) is larger than --objects-max ({args.objects_max})")
    if args.objects_max > 12:
        parser.error(f"--objects-max must be at most 12, got {args.objects_max}")
    if args.contact_sheet and not args.contact_sheet.lower().endswith((".png", ".jpg", ".jpeg")):
        parser.error(f"--contact-sheet must end in .png or .jpg, got {args.contact_sheet!r}")
    try:
        with tqdm(total=args.n, unit="scene", desc="scenes") as bar:
            summary = generate_dataset(args.out, args.n, args.seed, args.format, args.objects_min, args.objects_max,
                                       args.workers, args.contact_sheet, progress=bar.update,
                                       end_margin=args.end_margin, coloured_tables=args.coloured_tables,
                                       level_surround=args.level_surround, large_boxes=args.large_boxes)
    except (ValueError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    print(f"wrote {summary['scenes']} scenes with {summary['grasps']} grasps to {args.out}"
          + (f"; contact sheet {summary['contact_sheet']}" if summary["contact_sheet"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
