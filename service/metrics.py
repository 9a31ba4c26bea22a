"""Prometheus metrics, one registry per app (no process-global state): requests by route and
status, request latency per route, the latency of each processing stage of POST /grasp, and the
process's resident memory with the trims that gave freed memory back (service/workers.py)."""
from __future__ import annotations

import time

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

from service.schemas import STAGES

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
UNMATCHED_ROUTE = "unmatched"  # keeps the label set small whatever paths clients try
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})
OTHER_METHOD = "other"  # whatever method string a client makes up


class Metrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.requests = Counter("cffgn_requests", "HTTP requests by route and status.",
                                ["route", "method", "status"], registry=self.registry)
        self.latency = Histogram("cffgn_request_latency_seconds", "HTTP request latency by route.",
                                 ["route"], buckets=LATENCY_BUCKETS, registry=self.registry)
        self.stages = Histogram("cffgn_stage_latency_seconds", "POST /grasp latency of each processing stage.",
                                ["stage"], buckets=LATENCY_BUCKETS, registry=self.registry)
        self.grasps = Counter("cffgn_grasps", "Grasps returned.", registry=self.registry)
        self.memory_trims = Counter("cffgn_memory_trims", "Times freed memory went back to the system after a "
                                    "request (the process past its slack).", registry=self.registry)
        self.resident = Gauge("cffgn_resident_memory_bytes", "Resident memory of the process.", registry=self.registry)

    def observe_request(self, route: str, method: str, status: int, seconds: float) -> None:
        method = method if method in METHODS else OTHER_METHOD
        self.requests.labels(route=route, method=method, status=str(status)).inc()
        self.latency.labels(route=route).observe(seconds)

    def observe_grasp(self, timing_ms: dict[str, float], grasps: int) -> None:
        """One answered POST /grasp: its stages' latencies and the grasps it returned."""
        self.grasps.inc(grasps)
        for stage in STAGES:
            if stage in timing_ms:
                self.stages.labels(stage=stage).observe(timing_ms[stage] / 1000)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class MetricsMiddleware:
    """Pure ASGI middleware, outermost, so it also counts the 413s the body limit answers itself."""

    def __init__(self, app, metrics: Metrics, known_paths=None):
        self.app = app
        self.metrics = metrics
        self.known_paths = known_paths  # a callable giving the app's paths, asked only when needed

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        start = time.perf_counter()

        async def send_and_record(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            self.metrics.observe_request(self._route(scope), scope["method"], status, time.perf_counter() - start)

    def _route(self, scope) -> str:
        route = scope.get("route")
        if route is not None and getattr(route, "path", None):
            return route.path
        path = scope.get("path", "")
        return path if self.known_paths is not None and path in self.known_paths() else UNMATCHED_ROUTE
