"""`python -m service`: serve the app with Granian (settings from the environment, see service/settings.py).

Granian (an HTTP server in Rust, hyper's HTTP/1.1) because it bounds what clients can hold: a cap on
open connections (more wait in the kernel's backlog until one closes), a timeout on a connection's
request headers that also closes idle keep-alive connections, and a bounded wait for requests in
flight on SIGTERM. uvicorn times out none of these before the first request, and Hypercorn has no
connection cap. A stalled body is the app's to time out (service/limits.py). Embedded mode (the
server in this process's event loop, handed the app object) so that the model is loaded once,
before anything listens.
"""
from __future__ import annotations

import asyncio
import logging
import os
import re
import resource
import signal
import socket
import sys

from granian.constants import HTTPModes, Interfaces
from granian.http import HTTP1Settings
from granian.server.embed import Server

from service.app import create_app
from service.runner import GraspRunner
from service.settings import Settings

SHUTDOWN_MESSAGE = "cffgn service stopped"
# How Granian words a failed bind: "Address already in use (os error 98)", then a backtrace.
OS_ERROR = re.compile(r"(?P<reason>[^\n]+?) \(os error \d+\)")
# Descriptors kept for what is not a connection (the listening socket, the model, logs, threads' eventfds).
RESERVED_FILES = 64
# Each connection's read buffer at most (hyper's default is 408 KiB): it holds the request headers,
# so it bounds what a connection whose headers never end can take, and the body's chunks, which
# smaller buffers cut into more messages for the app (64 KiB cost a fifth of the raw-frame
# throughput, 128 KiB 4 %, within the spread of the rounds).
READ_BUFFER_BYTES = 128 * 1024


def connection_cap(settings: Settings) -> int:
    """CFFGN_MAX_CONNECTIONS, lowered where the open-file limit would run out first: connections
    past the cap wait to be accepted, where past the limit nothing would be accepted at all."""
    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        return settings.max_connections
    return max(1, min(settings.max_connections, soft - RESERVED_FILES))


def grasp_server(app, settings: Settings) -> Server:
    """The Granian server of ``app`` with the connection limits of ``settings`` (not yet started)."""
    cap = connection_cap(settings)
    if cap < settings.max_connections:
        print(f"connections capped at {cap} by the open-file limit (CFFGN_MAX_CONNECTIONS={settings.max_connections})",
              file=sys.stderr)
    server = Server(
        app, address=settings.host, port=settings.port, interface=Interfaces.ASGI, http=HTTPModes.http1,
        websockets=False,
        # Past the cap, connections wait in the kernel's backlog, unanswered, until one closes (the
        # kernel shortens the backlog to net.core.somaxconn).
        backlog=4096, backpressure=cap,
        http1_settings=HTTP1Settings(header_read_timeout=round(settings.keep_alive_timeout * 1000),
                                     max_buffer_size=READ_BUFFER_BYTES),
        log_access=True)
    # Not a keyword of the embedded server; its shutdown reads the attribute.
    server.workers_kill_timeout = settings.shutdown_timeout
    return server


def _check_address(settings: Settings) -> None:
    """OSError where the address cannot be listened on: said in one line before Granian starts and
    logs its own lines (a bind that fails later, in a race, still ends in one line: main)."""
    family = socket.AF_INET6 if ":" in settings.host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Granian binds: TIME_WAIT is no conflict
        probe.bind((settings.host, settings.port))


def _cannot_listen(settings: Settings, reason: str) -> int:
    print(f"error: cannot listen on {settings.host}:{settings.port}: {reason}", file=sys.stderr)
    return 2


def raise_open_file_limit() -> int:
    """Every connection holds a file descriptor, and containers often start with a soft limit of
    1024 (hard limits are far higher): a client opening idle connections faster than the keep-alive
    timeout closes them would use those up, and then nothing is accepted, /health included. The soft
    limit is raised to the hard one, as Go's runtime and nginx's worker_rlimit_nofile do, and the
    connection cap stays below it (``connection_cap``). Returns the soft limit now in force (a
    client flooding the service needs the same room: bench/connections.py, the reliability tests)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    ceiling = hard if hard != resource.RLIM_INFINITY else 1 << 20  # the kernel's default nr_open
    if soft != resource.RLIM_INFINITY and soft < ceiling:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (ceiling, hard))
        except (ValueError, OSError):  # a ceiling the kernel refuses: keep what the process was given
            pass
    return resource.getrlimit(resource.RLIMIT_NOFILE)[0]


def _quiet_after_timeout(loop: asyncio.AbstractEventLoop, context: dict) -> None:
    # Granian resolves a worker's shutdown future from its own thread once its connections have
    # drained: after the shutdown timeout has cancelled the worker, that late call finds the future
    # cancelled. Expected then, not an error.
    if not isinstance(context.get("exception"), (asyncio.InvalidStateError, asyncio.CancelledError)):
        loop.default_exception_handler(context)


async def serve(server: Server) -> bool:
    """Until SIGTERM or SIGINT; then at most the shutdown timeout for requests in flight. False where
    that timeout ended with requests still in flight."""
    loop = asyncio.get_running_loop()

    def stop() -> None:
        loop.set_exception_handler(_quiet_after_timeout)
        server.stop()

    for signum in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(signum, stop)
    try:
        await server.serve()
    except TimeoutError:  # the embedded server's shutdown timeout: requests still in flight are dropped
        print(f"stopped with requests still in flight after {server.workers_kill_timeout:g} s", file=sys.stderr)
        # Their tasks are cancelled next, as the event loop closes; Granian and Starlette would log
        # each cancellation as an error with its traceback.
        logging.disable(logging.CRITICAL)
        return False
    return True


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
    try:
        _check_address(settings)
    except OSError as error:  # in use, not permitted, no such address
        return _cannot_listen(settings, error.strerror or str(error))
    raise_open_file_limit()
    server = grasp_server(create_app(settings, runner), settings)
    # One process; concurrency comes from the worker threads (CFFGN_WORKERS) and onnxruntime's own.
    try:
        drained = asyncio.run(serve(server))
    except RuntimeError as error:  # Granian's socket errors: in use, not permitted, no such address
        failure = OS_ERROR.match(str(error))
        if failure is None:
            raise
        return _cannot_listen(settings, failure["reason"])
    print(SHUTDOWN_MESSAGE, file=sys.stderr, flush=True)
    if not drained:
        # Granian's worker thread still holds the dropped connections, and calling into an
        # interpreter that is finalising aborts the process (SIGABRT, a Rust panic): leave without
        # finalising it. Nothing is lost: the requests were dropped, the output is flushed.
        sys.stdout.flush()
        os._exit(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
