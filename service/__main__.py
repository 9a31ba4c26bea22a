"""`python -m service`: serve the app with uvicorn (settings from the environment, see service/settings.py)."""
from __future__ import annotations

import sys

import uvicorn

from service.app import create_app
from service.runner import GraspRunner
from service.settings import Settings


def main() -> int:
    try:
        settings = Settings.from_env()
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    # Loaded before uvicorn starts, so a missing or broken model is one line and exit 2, not
    # uvicorn's lifespan traceback; the lifespan still warms it up.
    try:
        runner = GraspRunner(settings.model_path, settings.threads)
    except FileNotFoundError as error:  # its message names the path and CFFGN_MODEL
        print(f"error: {error}", file=sys.stderr)
        return 2
    except Exception as error:  # onnxruntime raises its own types for unreadable models
        print(f"error: cannot load the model {settings.model_path}: {error}".rstrip(), file=sys.stderr)
        return 2
    # One process; concurrency comes from the worker threads (CFFGN_WORKERS) and onnxruntime's own.
    uvicorn.run(create_app(settings, runner), host=settings.host, port=settings.port, log_level="info")
    return 0


if __name__ == "__main__":
    sys.exit(main())
