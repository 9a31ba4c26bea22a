"""The service's settings, read from the environment in this one place (pydantic-settings).

Variables: CFFGN_MODEL (ONNX file), CFFGN_THREADS (onnxruntime intra-op threads, 0 = one per core),
CFFGN_WORKERS (requests decoded and run at once), CFFGN_QUEUE (requests admitted beyond those, waiting;
more get 503), CFFGN_MAX_BODY_BYTES, CFFGN_MAX_PIXELS, CFFGN_MEMORY_SLACK_MIB (growth past the warm
footprint before freed memory goes back to the system), CFFGN_API_KEY (unset: no key needed), HOST,
PORT; the connection limits: CFFGN_MAX_CONNECTIONS (open at once; more wait to be accepted), and in
seconds CFFGN_KEEP_ALIVE_TIMEOUT (idle connection, request headers included), CFFGN_READ_TIMEOUT (a
stalled body), CFFGN_SHUTDOWN_TIMEOUT (SIGTERM to exit); the gripper
the depth checks assume, in metres: CFFGN_GRIPPER_MAX_OPENING, CFFGN_GRIPPER_FINGER_WIDTH,
CFFGN_GRIPPER_FINGER_THICKNESS, CFFGN_GRIPPER_FINGER_DEPTH (defaults and bounds:
``grasp.checks.GRIPPER_LIMITS``).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pydantic import AliasChoices, Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from grasp.checks import GRIPPER_LIMITS, Gripper

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_MODEL = REPO_ROOT / "models" / "cffgn-synthetic.onnx"
if not DEFAULT_MODEL.is_file():  # an installed package carries it in service/models/ (pyproject.toml)
    DEFAULT_MODEL = Path(__file__).resolve().parent / "models" / DEFAULT_MODEL.name


def env(variable: str, default, **bounds):
    """A setting read from the environment variable ``variable`` (the field name also works in code)."""
    return Field(default, validation_alias=AliasChoices(variable), **bounds)


def gripper_field(name: str, default=..., description: str | None = None, variable: str | None = None):
    """A gripper dimension in metres with the bounds of ``GRIPPER_LIMITS`` (``default`` ... = its own)."""
    initial, bound = GRIPPER_LIMITS[name]
    alias = {"validation_alias": AliasChoices(variable)} if variable else {}
    return Field(initial if default is ... else default, gt=0, le=bound, allow_inf_nan=False, description=description,
                 **alias)


class Settings(BaseSettings):
    # Empty variables count as unset; only the variables named here are read.
    model_config = SettingsConfigDict(frozen=True, extra="forbid", env_ignore_empty=True, validate_by_name=True,
                                      env_prefix="", case_sensitive=True)

    model_path: Path = env("CFFGN_MODEL", DEFAULT_MODEL)
    threads: int = env("CFFGN_THREADS", 0, ge=0, le=256)
    workers: int = env("CFFGN_WORKERS", 2, ge=1, le=64)
    queue: int = env("CFFGN_QUEUE", 4, ge=0, le=1024)
    max_body_bytes: int = env("CFFGN_MAX_BODY_BYTES", 32 * 1024 * 1024, ge=1024)
    max_pixels: int = env("CFFGN_MAX_PIXELS", 4096 * 4096, ge=1)
    # Growth past the warm footprint that freed memory may keep before it goes back to the system.
    memory_slack_mib: int = env("CFFGN_MEMORY_SLACK_MIB", 256, ge=0, le=1 << 20)
    api_key: str | None = env("CFFGN_API_KEY", None)
    host: str = env("HOST", "127.0.0.1")
    port: int = env("PORT", 8000, ge=0, le=65535)
    max_connections: int = env("CFFGN_MAX_CONNECTIONS", 4096, ge=1, le=1 << 20)
    keep_alive_timeout: float = env("CFFGN_KEEP_ALIVE_TIMEOUT", 5.0, ge=0.001, le=3600)
    read_timeout: float = env("CFFGN_READ_TIMEOUT", 20.0, gt=0, le=3600)
    shutdown_timeout: float = env("CFFGN_SHUTDOWN_TIMEOUT", 8.0, gt=0, le=3600)
    gripper_max_opening: float = gripper_field("max_opening", variable="CFFGN_GRIPPER_MAX_OPENING")
    gripper_finger_width: float = gripper_field("finger_width", variable="CFFGN_GRIPPER_FINGER_WIDTH")
    gripper_finger_thickness: float = gripper_field("finger_thickness", variable="CFFGN_GRIPPER_FINGER_THICKNESS")
    gripper_finger_depth: float = gripper_field("finger_depth", variable="CFFGN_GRIPPER_FINGER_DEPTH")

    @property
    def gripper(self) -> Gripper:
        return Gripper(self.gripper_max_opening, self.gripper_finger_width, self.gripper_finger_thickness,
                       self.gripper_finger_depth)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> "Settings":
        """Settings from the environment (os.environ by default, else only ``environ``).

        Raises ValueError naming the variable when a value is invalid.
        """
        try:
            if environ is None:
                return cls()
            # model_validate reads only the mapping given, never os.environ.
            return cls.model_validate({name: value for name, value in environ.items()
                                       if name in ENVIRONMENT and value.strip()})
        except ValidationError as error:
            problems = "; ".join(f"{e['loc'][0]}={e.get('input')!r}: {e['msg']}" for e in error.errors())
            raise ValueError(f"invalid service settings: {problems}") from None


# Environment variable -> field name.
ENVIRONMENT = {variable: name for name, field in Settings.model_fields.items()
               for variable in field.validation_alias.choices}
