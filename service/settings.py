"""The service's settings, read from the environment in this one place.

Variables: CFFGN_MODEL (ONNX file), CFFGN_THREADS (onnxruntime intra-op threads, 0 = one per core),
CFFGN_WORKERS (requests processed at once, the rest queue), CFFGN_MAX_BODY_BYTES, CFFGN_MAX_PIXELS,
CFFGN_API_KEY (unset: no key needed), HOST, PORT.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MODEL = REPO_ROOT / "models" / "cffgn-synthetic.onnx"

# Environment variable -> field name.
ENVIRONMENT = {
    "CFFGN_MODEL": "model_path",
    "CFFGN_THREADS": "threads",
    "CFFGN_WORKERS": "workers",
    "CFFGN_MAX_BODY_BYTES": "max_body_bytes",
    "CFFGN_MAX_PIXELS": "max_pixels",
    "CFFGN_API_KEY": "api_key",
    "HOST": "host",
    "PORT": "port",
}


class Settings(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    model_path: Path = DEFAULT_MODEL
    threads: int = Field(0, ge=0, le=256)
    workers: int = Field(2, ge=1, le=64)
    max_body_bytes: int = Field(32 * 1024 * 1024, ge=1024)
    max_pixels: int = Field(4096 * 4096, ge=1)
    api_key: str | None = None
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> "Settings":
        """Settings from the environment (os.environ by default); empty variables count as unset.

        Raises ValueError naming the variable when a value is invalid.
        """
        environ = os.environ if environ is None else environ
        values = {field: environ[name] for name, field in ENVIRONMENT.items() if environ.get(name, "").strip()}
        try:
            return cls(**values)
        except ValidationError as error:
            names = {field: name for name, field in ENVIRONMENT.items()}
            problems = "; ".join(
                f"{names.get(str(e['loc'][0]), e['loc'][0])}={values.get(str(e['loc'][0]))!r}: {e['msg']}"
                for e in error.errors()
            )
            raise ValueError(f"invalid service settings: {problems}") from None
