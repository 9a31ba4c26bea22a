"""Freed memory goes back to the system only where the process has grown past its slack
(service.workers.MemoryKeeper); the real trim on glibc in a process of its own."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import pytest

from service.settings import Settings
from service.workers import MemoryKeeper, _MALLOC_TRIM
from tests.support.paths import REPO_ROOT

MIB = 1 << 20


class Process:
    """A resident size the test sets, and the trims asked for."""

    def __init__(self, resident: int):
        self.resident = resident
        self.trims = 0

    def read(self) -> int:
        return self.resident

    def trim(self) -> None:
        self.trims += 1
        self.resident = 100 * MIB


def test_trims_only_past_the_slack_over_the_warm_footprint():
    process = Process(100 * MIB)
    told = []
    keeper = MemoryKeeper(64 * MIB, on_trim=lambda: told.append(1), resident=process.read, trim=process.trim)
    process.resident = 500 * MIB
    keeper.after_request()  # not settled yet (warming up): nothing to count from
    assert process.trims == 0
    process.resident = 100 * MIB
    keeper.settle()
    for resident, trims in ((150 * MIB, 0), (164 * MIB, 0), (165 * MIB, 1), (100 * MIB, 1), (400 * MIB, 2)):
        process.resident = resident
        keeper.after_request()
        assert process.trims == trims, resident // MIB
    assert len(told) == 2  # the metrics' counter hears of each
    assert keeper.resident_now() == 100 * MIB


def test_without_proc_nothing_is_counted_or_trimmed():
    def unreadable() -> int:
        raise FileNotFoundError("/proc/self/statm")

    trims = []
    keeper = MemoryKeeper(0, resident=unreadable, trim=lambda: trims.append(1))
    keeper.settle()
    keeper.after_request()
    assert trims == [] and keeper.settled_bytes is None
    assert math.isnan(keeper.resident_now())  # the gauge says "unknown", not 0


def test_the_slack_setting_is_in_mib_and_bounded():
    assert Settings.from_env({"CFFGN_MEMORY_SLACK_MIB": "0"}).memory_slack_mib == 0
    with pytest.raises(ValueError, match="CFFGN_MEMORY_SLACK_MIB"):
        Settings.from_env({"CFFGN_MEMORY_SLACK_MIB": "-1"})


@pytest.mark.skipif(_MALLOC_TRIM is None, reason="malloc_trim is glibc's")
def test_glibc_keeps_freed_heap_blocks_until_the_keeper_trims():
    # In a process of its own: 200 MB in 64 KiB blocks (under glibc's mmap threshold: heap), every
    # 32nd kept so that the freed ones cannot merge into the heap's top and be released by free().
    script = textwrap.dedent("""
        import json
        from service.workers import MemoryKeeper, resident_bytes
        trims = []
        keeper = MemoryKeeper(0, on_trim=lambda: trims.append(1))
        keeper.settle()
        blocks = [bytearray(64 * 1024) for _ in range(3200)]
        grown = resident_bytes()
        kept = blocks[::32]
        del blocks
        freed = resident_bytes()
        keeper.after_request()
        print(json.dumps({"settled": keeper.settled_bytes, "grown": grown, "freed": freed,
                          "trimmed": resident_bytes(), "trims": len(trims)}))
    """)
    run = subprocess.run([sys.executable, "-c", script], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    sizes = json.loads(run.stdout)
    mib = {k: round(v / MIB) for k, v in sizes.items() if k != "trims"}
    assert sizes["grown"] - sizes["settled"] > 150 * MIB, mib
    assert sizes["freed"] - sizes["settled"] > 150 * MIB, mib  # free() alone gave nothing back
    assert sizes["trims"] == 1
    assert sizes["trimmed"] - sizes["settled"] < 50 * MIB, mib
