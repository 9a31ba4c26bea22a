"""`python -m bench.connections N [--max-connections C] [--keep-alive-timeout S]`: a connection flood
against the real server (``python -m service`` on loopback, the shipped model, 1 onnxruntime thread):
N idle connections opened as fast as one client can, then how long `GET /health` takes, how many
sockets the server holds and its resident memory before and after. The client raises its own
open-file limit to the hard one; connections beyond it, less 64 kept for the client's own use, are
counted as not opened."""
from __future__ import annotations

import argparse
import contextlib
import errno
import os
import socket
import sys
import tempfile
import time
from pathlib import Path

import httpx

from bench.server import ServerProcess, resident_kib
from service.__main__ import RESERVED_FILES, raise_open_file_limit
from service.settings import DEFAULT_MODEL

# What a non-blocking connect answers while the handshake goes on (0 where it is done at once).
CONNECTING = {0, errno.EINPROGRESS}


def open_sockets(pid: int) -> int:
    """Sockets among the file descriptors of process ``pid``."""
    count = 0
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        with contextlib.suppress(FileNotFoundError):  # closed since the listing
            count += os.readlink(fd).startswith("socket:")
    return count


def flood(server: ServerProcess, count: int, room: int) -> str:
    """``count`` idle connections, at most ``room`` of them (the rest counted as not opened), then
    GET /health: one line of figures."""
    rest_mib = resident_kib(server.pid) / 1024
    connections, refused = [], max(0, count - room)
    began = time.monotonic()
    for _ in range(count - refused):
        try:
            connection = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        except OSError:  # out of descriptors all the same (other processes' files, say)
            refused += 1
            continue
        connection.setblocking(False)  # no waiting for the handshake: as fast as the client can
        if connection.connect_ex(("127.0.0.1", server.port)) in CONNECTING:
            connections.append(connection)
        else:
            refused += 1
            connection.close()
    opened = time.monotonic() - began
    time.sleep(0.5)
    asked = time.monotonic()
    try:
        health = str(httpx.get(server.url + "/health", timeout=120).status_code)
    except httpx.HTTPError as error:
        health = type(error).__name__
    waited = time.monotonic() - asked
    line = (f"{len(connections)} idle connections opened in {opened:.1f} s ({refused} not opened); "
            f"GET /health {health} after {waited:.2f} s; the server holds {open_sockets(server.pid)} sockets, "
            f"{rest_mib:.0f} -> {resident_kib(server.pid) / 1024:.0f} MiB")
    for connection in connections:
        connection.close()
    return line


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.connections", description=__doc__.split("\n\n")[0])
    parser.add_argument("count", type=int, help="idle connections to open")
    parser.add_argument("--max-connections", type=int, help="CFFGN_MAX_CONNECTIONS of the server (default: its own)")
    parser.add_argument("--keep-alive-timeout", type=float, help="CFFGN_KEEP_ALIVE_TIMEOUT, seconds (default: its own)")
    args = parser.parse_args(argv)
    if args.count < 1:
        parser.error("count must be at least 1")
    # The server process inherits the raised limit; this one keeps descriptors for the /health probe,
    # the log and /proc, as the service keeps its own.
    room = raise_open_file_limit() - RESERVED_FILES
    env = {"CFFGN_THREADS": "1"}
    if args.max_connections is not None:
        env["CFFGN_MAX_CONNECTIONS"] = str(args.max_connections)
    if args.keep_alive_timeout is not None:
        env["CFFGN_KEEP_ALIVE_TIMEOUT"] = str(args.keep_alive_timeout)
    with tempfile.TemporaryDirectory() as scratch:
        try:
            with ServerProcess(DEFAULT_MODEL, Path(scratch) / "server.log", env=env) as server:
                print(flood(server, args.count, room))
        except RuntimeError as error:  # the server did not start: its output says why
            print(f"error: {error}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
