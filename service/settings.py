"""The service's settings, read from the environment in this one place.

Variables: CFFGN_MODEL (ONNX file), CFFGN_THREADS (onnxruntime intra-op threads, 0 = one per core),
CFFGN_WORKERS (requests processed at once, the rest queue), CFFGN_MAX_BODY_BYTES, CFFGN_MAX_PIXELS,
CFFGN_API_KEY (unset: no key needed), HOST, PORT; the gripper the depth checks assume, in metres:
CFFGN_GRIPPER_MAX_OPENING, CFFGN_GRIPPER_FINGER_WIDTH, CFFGN_GRIPPER_FINGER_THICKNESS,
CFFGN_GRIPPER_FINGER_DEPTH (defaults and bounds: ``grasp.checks.GRIPPER_LIMITS``).
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from grasp.checks import GRIPPER_LIMITS, Gripper

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MODEL = REPO_ROOT / "models" / "cffgn-synthetic.onnx"
if not DEFAULT_MODEL.is_file():  # an installed package carries it in service/models/ (pyproject.toml)
    DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / DEFAULT_MODEL.name

# Environment variable -> field name.
ENVIRONMENT = {
    "CFFGN_MODEL": "model_path",
    "CFFGN_THREADS": "threads",
    "CFFGN_WORKERS": "workers",
    "CFFGN_MAX_BODY_BYTES": "max_body_bytes",
    "CFFGN_MAX_PIXELS": "max_pixels",
    "CFFGN_API_KEY": "api_key",
    "CFFGN_GRIPPER_MAX_OPENING": "gripper_max_opening",
    "CFFGN_GRIPPER_FINGER_WIDTH": "gripper_finger_width",
    "CFFGN_GRIPPER_FINGER_THICKNESS": "gripper_finger_thickness",
    "CFFGN_GRIPPER_FINGER_DEPTH": "gripper_finger_depth",
    "HOST": "host",
    "PORT": "port",
}


def gripper_field(name: str, default=..., description: str | None = None):
    """A gripper dimension in metres with the bounds of ``GRIPPER_LIMITS`` (``default`` ... = its own)."""
    initial, bound = GRIPPER_LIMITS[name]
    return Field(initial if default is ... else default, gt=0, le=bound, allow_inf_nan=False, description=description)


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
    gripper_max_opening: float = gripper_field("max_opening")
    gripper_finger_width: float = gripper_field("finger_width")
    gripper_finger_thickness: float = gripper_field("finger_thickness")
    gripper_finger_depth: float = gripper_field("finger_depth")

    @property
    def gripper(self) -> Gripper:
        return Gripper(self.gripper_max_opening, self.gripper_finger_width, self.gripper_finger_thickness,
                       self.gripper_finger_depth)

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
