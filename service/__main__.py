"""`python -m service`: serve the app with Hypercorn (settings from the environment, see service/settings.py).

Hypercorn rather than uvicorn because it bounds what a client can hold: uvicorn never times out a
connection before its first request nor a request whose headers or body stop half way, Hypercorn
closes an idle connection (headers included) after its keep-alive timeout, a stalled read after
its read timeout, and stops waiting for requests in flight after its graceful timeout on SIGTERM.
"""
from __future__ import annotations

import asyncio
import logging
import sys

from hypercorn.asyncio import serve
from hypercorn.config import Config

from service.app import create_app
from service.runner import GraspRunner
from service.settings import Settings

SHUTDOWN_MESSAGE = "cffgn service stopped"


def server_config(settings: Settings) -> Config:
    config = Config()
    host = f"[{settings.host}]" if ":" in settings.host else settings.host  # an IPv6 address
    config.bind = [f"{host}:{settings.port}"]
    config.keep_alive_timeout = settings.keep_alive_timeout
    config.read_timeout = settings.read_timeout
    config.graceful_timeout = settings.shutdown_timeout
    config.accesslog = "-"
    config.errorlog = "-"
    return config


def main() -> int:
    try:
        settings = Settings.from_env()
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    # Loaded before the server starts, so a missing or broken model is one line and exit 2, not a
    # lifespan traceback; the lifespan still warms it up.
    try:
        runner = GraspRunner(settings.model_path, settings.threads)
    except FileNotFoundError as error:  # its message names the path and CFFGN_MODEL
        print(f"error: {error}", file=sys.stderr)
        return 2
    except Exception as error:  # onnxruntime raises its own types for unreadable models
        print(f"error: cannot load the model {settings.model_path}: {error}".rstrip(), file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    # One process; concurrency comes from the worker threads (CFFGN_WORKERS) and onnxruntime's own.
    asyncio.run(serve(create_app(settings, runner), server_config(settings)))
    print(SHUTDOWN_MESSAGE, file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
