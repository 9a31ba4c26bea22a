"""`python -m service.spec [--out openapi/openapi.json] [--check]`: the app's OpenAPI document.

The committed openapi/openapi.json is written by `make openapi`; `--check` (and a test) fail when
the app and the committed file differ. No model is loaded to build the document.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from service.app import create_app
from service.settings import REPO_ROOT, Settings

DEFAULT_PATH = REPO_ROOT / "openapi" / "openapi.json"


def openapi_document() -> dict:
    return create_app(Settings()).openapi()


def render(document: dict) -> str:
    return json.dumps(document, indent=2, sort_keys=True) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m service.spec", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_PATH, help="where to write it (default %(default)s)")
    parser.add_argument("--check", action="store_true", help="compare with --out instead of writing it")
    args = parser.parse_args(argv)
    text = render(openapi_document())
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text:
            print(f"error: {args.out} differs from the app's OpenAPI document; run `make openapi`", file=sys.stderr)
            return 1
        print(f"{args.out} is up to date")
        return 0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
