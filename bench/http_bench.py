"""End to end over HTTP: the real server (``python -m service`` under uvicorn, loopback) answering
POST /grasp with the 640 x 480 PNG pair, at concurrency 1 (sequential), 4 and 16, each for a
bounded time, with ``maps=none`` and with the maps. The client runs on the same machine."""
from __future__ import annotations

import asyncio
import time
from pathlib import Path

import httpx
from tqdm import tqdm

from bench.server import ServerProcess, resident_kib
from bench.timing import summarize
from service.schemas import MAPS_CHOICES

CONCURRENCY = (1, 4, 16)


async def load(url: str, rgb: bytes, depth: bytes, params: dict, concurrency: int, seconds: float,
               label: str = "http") -> dict:
    """``concurrency`` clients posting back to back for ``seconds``; latencies of the successes,
    the status of every failure, the achieved throughput."""
    latencies: list[float] = []
    failures: dict[str, int] = {}
    files = {"rgb": ("rgb.png", rgb, "image/png"), "depth": ("depth.png", depth, "image/png")}
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    with tqdm(desc=label, unit="req", leave=False) as bar:
        async with httpx.AsyncClient(timeout=60, limits=limits) as client:
            # One request per client first, untimed: connections open, the server's threads warm.
            await asyncio.gather(*(client.post(url, files=files, params=params) for _ in range(concurrency)))
            deadline = time.perf_counter() + seconds

            async def client_loop():
                while time.perf_counter() < deadline:
                    start = time.perf_counter()
                    try:
                        response = await client.post(url, files=files, params=params)
                        ok = response.status_code == 200 and "grasps" in response.json()
                        key = str(response.status_code)
                    except (httpx.HTTPError, ValueError) as error:
                        ok, key = False, type(error).__name__
                    if ok:
                        latencies.append((time.perf_counter() - start) * 1000)
                    else:
                        failures[key] = failures.get(key, 0) + 1
                    bar.update()

            began = time.perf_counter()
            await asyncio.gather(*(client_loop() for _ in range(concurrency)))
            elapsed = time.perf_counter() - began
    result = {"concurrency": concurrency, "seconds": elapsed, "requests": len(latencies),
              "errors": sum(failures.values()), "failures": failures,
              "per_s": len(latencies) / elapsed, "samples_ms": [round(v, 3) for v in latencies]}
    if latencies:
        result["latency"] = summarize(latencies)
    return result


def run_http_bench(model: Path, rgb: bytes, depth: bytes, threads: int, workers: int, seconds: float,
                   log: Path, concurrency=CONCURRENCY) -> dict:
    env = {"CFFGN_THREADS": str(threads), "CFFGN_WORKERS": str(workers)}
    with ServerProcess(model, log, env=env) as server:
        runs = []
        for maps in MAPS_CHOICES:
            for level in concurrency:
                result = asyncio.run(load(server.url + "/grasp", rgb, depth, {"maps": maps}, level, seconds,
                                          f"http maps={maps} c={level}"))
                runs.append({"maps": maps, **result})
        rss_kib = resident_kib(server.pid)
    return {"threads": threads, "workers": workers, "seconds_each": seconds, "server_rss_mib": rss_kib / 1024,
            "runs": runs}
