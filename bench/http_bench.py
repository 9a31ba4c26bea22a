"""End to end over HTTP: the real server (``python -m service`` under Granian, loopback) answering
POST /grasp with the 640 x 480 scene as PNG + 16-bit PNG (at concurrency 1, 4 and 16, with
``maps=none`` and with the maps), as raw frames (with and without the depth checks), as JPEG +
16-bit PNG, and POST /v2/models/cffgn/infer with the network input as a binary tensor, each for a
bounded time, from an httpx client. The raw frames also come sequentially from a plain socket
that sends a body encoded once: the server's share without an HTTP client library's. The clients
run on the same machine and share its cores with the server."""
from __future__ import annotations

import asyncio
import json
import socket
import time
from pathlib import Path

import h11
import httpx
import numpy as np
from tqdm import tqdm

from bench.report import HTTPX_CLIENT
from bench.server import ServerProcess, cpu_and_faults, resident_kib
from grasp.timing import summarize
from service.schemas import MAPS_CHOICES
from service.v2 import HEADER_LENGTH, MODEL_NAME

CONCURRENCY = (1, 4, 16)
V2_INPUT = "v2-binary"
SOCKET_CLIENT = "socket"
# (upload kind, maps, checks, concurrency levels) beyond the PNG pair's full grid.
FAST_RUNS = (("raw", "none", True, (1, 4)), ("raw", "none", False, (1, 4)), ("jpeg+png16", "none", True, (1,)),
             (V2_INPUT, "none", False, (1, 4)))


def grasp_request(rgb: bytes, depth: bytes, params: dict) -> dict:
    """httpx keyword arguments of a multipart POST /grasp, one network pass over the centred 224 x 224
    square (``roi=centre&rotations=1``: the fast path the targets are about; the defaults without
    intrinsics, ``roi=peak&rotations=auto``, add a first look and turn the window four times)."""
    return {"files": {"rgb": ("rgb", rgb, "application/octet-stream"),
                      "depth": ("depth", depth, "application/octet-stream")},
            "params": {"roi": "centre", "rotations": "1", **params}}


def v2_request(batch: np.ndarray) -> dict:
    """httpx keyword arguments of a binary-tensor POST /v2/models/cffgn/infer of ``batch`` (FP32 N x 4 x H x W)."""
    header = json.dumps({"inputs": [{"name": "rgbd", "shape": list(batch.shape), "datatype": "FP32",
                                     "parameters": {"binary_data_size": batch.nbytes}}],
                         "parameters": {"binary_data_output": True}}).encode()
    return {"content": header + np.ascontiguousarray(batch, "<f4").tobytes(),
            "headers": {HEADER_LENGTH: str(len(header)), "Content-Type": "application/octet-stream"}}


async def load_requests(url: str, request: dict, concurrency: int, seconds: float, label: str = "http") -> dict:
    """``concurrency`` clients posting ``request`` (httpx keyword arguments) back to back for
    ``seconds``; latencies of the 200s, the status of every failure, the achieved throughput."""
    latencies: list[float] = []
    failures: dict[str, int] = {}
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    with tqdm(desc=label, unit="req", leave=False) as bar:
        async with httpx.AsyncClient(timeout=60, limits=limits) as client:
            # One request per client first, untimed: connections open, the server's threads warm.
            await asyncio.gather(*(client.post(url, **request) for _ in range(concurrency)))
            deadline = time.perf_counter() + seconds

            async def client_loop():
                while time.perf_counter() < deadline:
                    start = time.perf_counter()
                    try:
                        response = await client.post(url, **request)
                        ok, key = response.status_code == 200, str(response.status_code)
                    except httpx.HTTPError as error:
                        ok, key = False, type(error).__name__
                    if ok:
                        latencies.append((time.perf_counter() - start) * 1000)
                    else:
                        failures[key] = failures.get(key, 0) + 1
                    bar.update()

            began = time.perf_counter()
            await asyncio.gather(*(client_loop() for _ in range(concurrency)))
            elapsed = time.perf_counter() - began
    return _load_result(concurrency, elapsed, latencies, failures)


def _load_result(concurrency: int, elapsed: float, latencies: list[float], failures: dict[str, int]) -> dict:
    result = {"concurrency": concurrency, "seconds": elapsed, "requests": len(latencies),
              "errors": sum(failures.values()), "failures": failures,
              "per_s": len(latencies) / elapsed, "samples_ms": [round(v, 3) for v in latencies]}
    if latencies:
        result["latency"] = summarize(latencies)
    return result


async def load(url: str, rgb: bytes, depth: bytes, params: dict, concurrency: int, seconds: float,
               label: str = "http") -> dict:
    """``load_requests`` of a multipart POST /grasp of ``rgb`` and ``depth``."""
    return await load_requests(url, grasp_request(rgb, depth, params), concurrency, seconds, label)


def _socket_exchange(sock: socket.socket, request: httpx.Request, body: bytes) -> tuple[int, bool]:
    """One request over ``sock``, the body sent as it is: the answer's status and whether the
    connection can carry the next request."""
    connection = h11.Connection(h11.CLIENT)
    sock.sendall(connection.send(h11.Request(method=request.method, target=request.url.raw_path,
                                             headers=list(request.headers.raw))))
    for piece in connection.send_with_data_passthrough(h11.Data(data=body)):
        sock.sendall(piece)
    connection.send(h11.EndOfMessage())
    status = 0
    while True:
        event = connection.next_event()
        if event is h11.NEED_DATA:
            connection.receive_data(sock.recv(1 << 16))
        elif isinstance(event, h11.Response):
            status = event.status_code
        elif isinstance(event, h11.EndOfMessage):
            return status, connection.our_state is h11.DONE and connection.their_state is h11.DONE


def socket_requests(url: str, request: dict, seconds: float) -> dict:
    """``load_requests`` at concurrency 1 from a plain socket, the body encoded once by httpx."""
    prepared = httpx.Request("POST", url, **request)
    body = prepared.read()
    address = (prepared.url.host, prepared.url.port)
    latencies: list[float] = []
    failures: dict[str, int] = {}
    sock = None
    began = None  # the first exchange is untimed, as the httpx clients' first request
    while began is None or time.perf_counter() - began < seconds:
        if sock is None:
            sock = socket.create_connection(address, timeout=60)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # as httpx's: no waiting for ACKs
        start = time.perf_counter()
        try:
            status, reusable = _socket_exchange(sock, prepared, body)
        except (OSError, h11.ProtocolError) as error:
            status, reusable = type(error).__name__, False
        if began is None:
            began = time.perf_counter()
        elif status == 200:
            latencies.append((time.perf_counter() - start) * 1000)
        else:
            failures[str(status)] = failures.get(str(status), 0) + 1
        if not reusable:
            sock.close()
            sock = None
    elapsed = time.perf_counter() - began
    if sock is not None:
        sock.close()
    return _load_result(1, elapsed, latencies, failures)


def _runs(parts: dict[str, tuple[bytes, bytes, dict]], network_input: np.ndarray):
    """(row description, path, request) of every measured run, in report order."""
    rgb, depth, params = parts["png+png16"]
    for maps in MAPS_CHOICES:
        for level in CONCURRENCY:
            yield {"input": "png+png16", "maps": maps, "checks": True, "concurrency": level,
                   "client": HTTPX_CLIENT}, "/grasp", grasp_request(rgb, depth, {**params, "maps": maps})
    for kind, maps, checks, levels in FAST_RUNS:
        for level in levels:
            row = {"input": kind, "maps": maps, "checks": checks, "concurrency": level, "client": HTTPX_CLIENT}
            if kind == V2_INPUT:
                yield row, f"/v2/models/{MODEL_NAME}/infer", v2_request(network_input)
            else:
                rgb, depth, params = parts[kind]
                yield row, "/grasp", grasp_request(rgb, depth, {**params, "maps": maps, "checks": str(checks).lower()})
    rgb, depth, params = parts["raw"]
    yield {"input": "raw", "maps": "none", "checks": False, "concurrency": 1, "client": SOCKET_CLIENT}, "/grasp", \
        grasp_request(rgb, depth, {**params, "maps": "none", "checks": "false"})


def run_http_bench(model: Path, parts: dict[str, tuple[bytes, bytes, dict]], network_input: np.ndarray,
                   threads: int, workers: int, seconds: float, log: Path) -> dict:
    """``parts``: the scene as each kind of upload; ``network_input``: its 1 x 4 x H x W tensor (for /v2)."""
    # Every client admitted (none refused as busy): the bench measures throughput, not admission.
    env = {"CFFGN_THREADS": str(threads), "CFFGN_WORKERS": str(workers),
           "CFFGN_QUEUE": str(max(0, max(CONCURRENCY) - workers))}
    with ServerProcess(model, log, env=env) as server:
        runs = []
        for row, path, request in _runs(parts, network_input):
            label = f"http {row['input']} maps={row['maps']} c={row['concurrency']}"
            cpu, faults = cpu_and_faults(server.pid)
            if row["client"] == SOCKET_CLIENT:
                result = socket_requests(server.url + path, request, seconds)
            else:
                result = asyncio.run(load_requests(server.url + path, request, row["concurrency"], seconds, label))
            # Both loaders first send one untimed request per client.
            served = result["requests"] + result["errors"] + row["concurrency"]
            cpu_after, faults_after = cpu_and_faults(server.pid)
            runs.append({**row, **result, "server_cpu_ms": (cpu_after - cpu) * 1000 / served,
                         "server_faults": (faults_after - faults) / served})
        rss_kib = resident_kib(server.pid)
    return {"threads": threads, "workers": workers, "seconds_each": seconds, "server_rss_mib": rss_kib / 1024,
            "runs": runs}
