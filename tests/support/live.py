"""A live server for the tests: the app under Granian in a thread, as `python -m service` serves it
(no tests here). Test modules import the fixtures they use."""
from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import subprocess
import threading
import time
import urllib.request

import httpx
import pytest

from bench.server import free_port
from service.__main__ import grasp_server
from service.app import create_app
from service.settings import Settings
from tests.support.service import controlled_model_path

BODY_LIMIT = 4 * 1024 * 1024  # a float32 640 x 480 TIFF is 1.2 MB


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    return controlled_model_path(tmp_path_factory.mktemp("live-model"))


def free_socket() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(("127.0.0.1", 0))
    return sock


@pytest.fixture(scope="module")
def server(model_path):
    """The app under Granian (as ``python -m service`` serves it) in a thread; yields its base URL."""
    settings = Settings(model_path=model_path, threads=1, workers=4, queue=28, max_body_bytes=BODY_LIMIT)
    with running_server(settings) as url:
        yield url


@contextlib.contextmanager
def running_server(settings: Settings):
    """The app with ``settings`` served by Granian in a thread; yields its base URL."""
    settings = settings.model_copy(update={"host": "127.0.0.1", "port": free_port()})
    server = grasp_server(create_app(settings), settings)
    loops = []

    async def serve():
        loops.append(asyncio.get_running_loop())
        await server.serve()

    thread = threading.Thread(target=lambda: asyncio.run(serve()), daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{settings.port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            if httpx.get(url + "/ready", timeout=2).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("the test server did not start")
        time.sleep(0.05)
    try:
        yield url
    finally:
        loops[0].call_soon_threadsafe(server.stop)
        thread.join(timeout=10)


def wait_until_ready(port: int, process: subprocess.Popen, what: str, timeout: float = 60.0) -> None:
    """Until a server ``process`` started on ``port`` answers GET /ready as ready; fails the test with
    its output where it exits or takes longer than ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/ready", timeout=2) as reply:
                assert json.loads(reply.read())["ready"] is True
                return
        except OSError:
            if process.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"{what} did not start:\n{process.communicate()[0]}")
            time.sleep(0.2)
