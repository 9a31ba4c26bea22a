"""The worker threads that run the requests' work, and the memory that work frees.

glibc keeps freed blocks in its heaps for the next allocation and raises its mmap threshold (up to
32 MB) after a large block is freed: steady traffic reuses the same warm pages, but one 4096 x 4096
request would leave the process hundreds of MB larger for good. A fixed low mmap threshold (1 MB,
what the service used before) returns every large buffer at once, but then every request maps its
buffers afresh and faults their pages in: about 1500 page faults a raw 640 x 480 request, 4-7 ms on
the 2-core VM of docs/benchmarks.md. So the heaps keep glibc's own behaviour, and after a request
the process is trimmed (``malloc_trim``: the free pages of every arena back to the system) only
where it has grown more than ``slack`` bytes past its footprint when warm.
"""
from __future__ import annotations

import ctypes
import os
from collections.abc import Callable
from typing import TypeVar

import anyio
from starlette.requests import Request

T = TypeVar("T")
PAGE_BYTES = os.sysconf("SC_PAGE_SIZE")
try:
    _MALLOC_TRIM = ctypes.CDLL("libc.so.6").malloc_trim
except (OSError, AttributeError):  # not glibc: its allocator returns memory its own way
    _MALLOC_TRIM = None


def resident_bytes() -> int:
    """This process's resident memory (the second field of /proc/self/statm, in pages)."""
    with open("/proc/self/statm", "rb") as statm:
        return int(statm.read().split()[1]) * PAGE_BYTES


def glibc_trim() -> None:
    """``malloc_trim(0)``: the free memory of glibc's heaps back to the system (nothing without glibc)."""
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


class MemoryKeeper:
    """``settle()`` once warm, ``after_request()`` after each request's work (on its worker thread);
    ``on_trim`` is called after each trim. Without /proc nothing is counted and nothing trimmed."""

    def __init__(self, slack_bytes: int, on_trim: Callable[[], object] = lambda: None,
                 resident: Callable[[], int] = resident_bytes, trim: Callable[[], object] = glibc_trim):
        self.slack_bytes = slack_bytes
        self.on_trim = on_trim
        self._resident = resident
        self._trim = trim
        self.settled_bytes: int | None = None

    def settle(self) -> None:
        """The footprint when warm: what the slack is counted from."""
        self.settled_bytes = self._measure()

    def after_request(self) -> None:
        if self.settled_bytes is None:
            return
        resident = self._measure()
        if resident is not None and resident > self.settled_bytes + self.slack_bytes:
            self._trim()
            self.on_trim()

    def resident_now(self) -> float:
        """The process's resident size in bytes now (NaN without /proc): the metrics' gauge."""
        measured = self._measure()
        return float("nan") if measured is None else float(measured)

    def _measure(self) -> int | None:
        try:
            return self._resident()
        except (OSError, ValueError, IndexError):  # no /proc: nothing to count from
            return None


async def run_in_worker(request: Request, work: Callable[..., T], *args) -> T:
    """``work(*args)`` on a worker thread, at most CFFGN_WORKERS at once; then, on the same thread
    (a trim can take milliseconds), the process trimmed where its requests have left it too large."""
    keeper: MemoryKeeper = request.app.state.memory

    def run() -> T:
        try:
            return work(*args)
        finally:
            keeper.after_request()

    return await anyio.to_thread.run_sync(run, limiter=request.app.state.limiter)
