"""Where the benchmarked ONNX models come from: the shipped model when it exists, otherwise (and
for the references) a freshly initialised network exported with ``python -m export --arch``."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from service.settings import DEFAULT_MODEL, REPO_ROOT

SHIPPED_MODEL = DEFAULT_MODEL
# What a fresh export depends on: when none of these change, a cached export is the same network.
EXPORT_SOURCES = ("training/model.py", "training/layers.py", "training/references.py", "export/onnx_export.py",
                  "export/__main__.py")
CACHE_ENV = "CFFGN_BENCH_CACHE"


@dataclass(frozen=True)
class ModelFile:
    arch: str
    path: Path
    source: str  # "shipped", "given" (--model) or "fresh" (randomly initialised, seed 0): said in every report

    def describe(self) -> str:
        origin = {"shipped": "the shipped model", "given": "the given file"}.get(
            self.source, "freshly initialised weights (seed 0)")
        return f"{self.arch}: {self.path.name} ({origin})"  # the file, not where this machine keeps it


def export_fresh(arch: str, out: Path) -> Path:
    """Export a freshly initialised ``arch`` to ``out`` (reused when it is already there)."""
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    result = subprocess.run([sys.executable, "-m", "export", "--arch", arch, "--out", str(out)],
                            cwd=REPO_ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"python -m export --arch {arch} failed:\n{result.stderr[-2000:]}")
    return out


def export_key(arch: str) -> str:
    digest = hashlib.sha256(arch.encode())
    for name in EXPORT_SOURCES:
        path = REPO_ROOT / name
        digest.update(path.read_bytes() if path.is_file() else b"")
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """Where the bench keeps fresh exports between runs (GR-ConvNet's takes a minute): $CFFGN_BENCH_CACHE
    or ~/.cache/cffgn-bench; a file's name holds the hash of the code that made it."""
    return Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "cffgn-bench")


def cached_export(arch: str, cache: Path | None = None) -> Path:
    return export_fresh(arch, (cache or cache_dir()) / f"{arch}-{export_key(arch)}.onnx")


def cffgn_model(workdir: Path, shipped: Path = SHIPPED_MODEL) -> ModelFile:
    """The shipped CFFGN model, or a fresh export of ``cffgn`` into ``workdir`` when it is absent."""
    if shipped.is_file():
        return ModelFile("cffgn", shipped, "shipped")
    return ModelFile("cffgn", export_fresh("cffgn", workdir / "cffgn-fresh.onnx"), "fresh")


def reference_model(arch: str, workdir: Path) -> ModelFile:
    return ModelFile(arch, export_fresh(arch, workdir / f"{arch}-fresh.onnx"), "fresh")
