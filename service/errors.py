"""The one error type a request can fail with; the app renders it as {"error": CODE, "detail": MESSAGE}."""
from __future__ import annotations


class ServiceError(Exception):
    """A client's request cannot be served: HTTP status, a stable machine-readable code, a human message."""

    def __init__(self, status: int, code: str, detail: str):
        super().__init__(detail)
        self.status = status
        self.code = code
        self.detail = detail


def bad_request(code: str, detail: str) -> ServiceError:
    return ServiceError(400, code, detail)


def unprocessable(code: str, detail: str) -> ServiceError:
    return ServiceError(422, code, detail)


def unsupported(code: str, detail: str) -> ServiceError:
    return ServiceError(415, code, detail)


def too_large(code: str, detail: str) -> ServiceError:
    return ServiceError(413, code, detail)


PYDANTIC_VALUE_ERROR = "Value error, "  # what pydantic puts before a validator's ValueError message


def validation_message(errors, empty_location: str = "") -> str:
    """Pydantic's errors as one line, ``location: message; ...`` (FastAPI's "query"/"body" prefixes
    left out); an error without a location is put at ``empty_location`` where one is given."""
    parts = []
    for error in errors:
        location = ".".join(str(p) for p in error.get("loc", ()) if p not in ("query", "body")) or empty_location
        message = error.get("msg", "invalid").removeprefix(PYDANTIC_VALUE_ERROR)  # our validators' own words
        parts.append(f"{location}: {message}" if location else message)
    return "; ".join(parts)
