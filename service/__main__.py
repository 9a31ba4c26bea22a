"""`python -m service`: serve the app with Hypercorn (settings from the environment, see service/settings.py).

Hypercorn rather than uvicorn because it bounds what a client can hold: uvicorn never times out a
connection before its first request nor a request whose headers or body stop half way, Hypercorn
closes an idle connection (headers included) after its keep-alive timeout and stops waiting for
requests in flight after its graceful timeout on SIGTERM. A stalled body is the app's to time out
(service/limits.py): Hypercorn's read timeout would also cut requests still being processed.
"""
from __future__ import annotations

import asyncio
import ctypes
import resource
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
    config.graceful_timeout = settings.shutdown_timeout
    config.accesslog = "-"
    config.errorlog = "-"
    config.include_server_header = False  # the server and its version tell a scanner nothing it needs
    return config


def _return_freed_memory() -> None:
    """glibc keeps freed blocks below its mmap threshold in its heaps, and raises that threshold (up
    to 32 MB) each time a larger block is freed, so one 4096 x 4096 request left the process hundreds
    of MB larger for good. A fixed threshold gives every large array its own mapping, unmapped when
    freed."""
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc: its allocator is left as it is
        return
    m_mmap_threshold = -3  # mallopt's M_MMAP_THRESHOLD
    libc.mallopt(m_mmap_threshold, 1 << 20)


def _raise_open_file_limit() -> None:
    """Every connection holds a file descriptor, and containers often start with a soft limit of
    1024 (hard limits are far higher): a client opening idle connections faster than the keep-alive
    timeout closes them would use those up, and then nothing is accepted, /health included. The soft
    limit is raised to the hard one, as Go's runtime and nginx's worker_rlimit_nofile do."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    ceiling = hard if hard != resource.RLIM_INFINITY else 1 << 20  # the kernel's default nr_open
    if soft != resource.RLIM_INFINITY and soft < ceiling:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (ceiling, hard))
        except (ValueError, OSError):  # a ceiling the kernel refuses: keep what the process was given
            pass


def _ignore_cancelled(loop: asyncio.AbstractEventLoop, context: dict) -> None:
    # Connections still open when the graceful timeout ends are cancelled: expected, not an error.
    if not isinstance(context.get("exception"), asyncio.CancelledError):
        loop.default_exception_handler(context)


async def _serve(app, config: Config) -> None:
    asyncio.get_running_loop().set_exception_handler(_ignore_cancelled)
    await serve(app, config)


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
    config = server_config(settings)
    # Bound here rather than by Hypercorn, which binds only after the lifespan has started and then
    # buries a port already in use under the cancelled lifespan's tracebacks.
    try:
        sockets = config.create_sockets().insecure_sockets
    except OSError as error:  # in use, not permitted, no such address
        print(f"error: cannot listen on {config.bind[0]}: {error.strerror or error}", file=sys.stderr)
        return 2
    config.bind = [f"fd://{sock.detach()}" for sock in sockets]  # Hypercorn owns (and closes) them from here
    _return_freed_memory()
    _raise_open_file_limit()
    # One process; concurrency comes from the worker threads (CFFGN_WORKERS) and onnxruntime's own.
    asyncio.run(_serve(create_app(settings, runner), config))
    print(SHUTDOWN_MESSAGE, file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
