"""Limits as pure ASGI middleware, each answering with the service's JSON error.

Body limit: a declared Content-Length over the limit is refused before anything is read, and a
streamed (chunked) body is counted as it arrives and refused as soon as it passes the limit; the
rest is never read (413). A body that stops arriving for ``read_timeout`` seconds is answered 408
(the server's own timeouts cover idle connections and headers, not a body the app is waiting for,
and a server-wide read timeout would also cut requests still being processed). Starlette's own RequestBodyLimitMiddleware is not used: it answers a
declared over-limit length with a plain-text 413 of its own, not the API's JSON error body.

Admission: at most ``capacity`` requests to the upload routes at once (each holds its body, then a
worker's decoded images), so peak memory stays within the budget; the next one is answered 503 with
Retry-After, its body read and dropped first (inside the body limit and its timeout) because most
clients cannot read an answer that comes while they are still sending.

Security headers: no MIME sniffing, no framing, on every answer; and a Server header that names the
service rather than the HTTP server (a scanner learns nothing from it).
"""
from __future__ import annotations

import json
from collections.abc import Callable

import anyio

RETRY_AFTER_SECONDS = 1
SECURITY_HEADERS = [(b"x-content-type-options", b"nosniff"), (b"x-frame-options", b"DENY"),
                    (b"content-security-policy", b"frame-ancestors 'none'"), (b"server", b"cffgn")]


def _error_body(code: str, detail: str) -> bytes:
    return json.dumps({"error": code, "detail": detail}).encode()


async def send_json_error(send, status: int, code: str, detail: str, headers=()) -> None:
    body = _error_body(code, detail)
    await send({
        "type": "http.response.start",
        "status": status,
        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close"), *headers],
    })
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    def __init__(self, app, max_body_bytes: int, read_timeout: float | None = None):
        self.app = app
        self.limit = max_body_bytes
        self.read_timeout = read_timeout

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None:
            try:
                length = int(declared)
            except ValueError:
                await send_json_error(send, 400, "invalid_content_length", "Content-Length is not a number")
                return
            if length > self.limit:
                await send_json_error(send, 413, "body_too_large",
                                      f"the request body ({length} bytes) is over the limit of {self.limit} bytes")
                return

        received = 0
        refused = False
        started = False
        body_complete = False

        async def refuse(status: int, code: str, detail: str) -> dict:
            nonlocal refused
            refused = True
            if not started:
                await send_json_error(send, status, code, detail)
            # To the app the client has gone; whatever it answers now is dropped below.
            return {"type": "http.disconnect"}

        async def counting_receive():
            nonlocal received, body_complete
            if refused:
                return {"type": "http.disconnect"}
            if body_complete:  # waiting for the client to go away: no deadline
                return await receive()
            with anyio.move_on_after(self.read_timeout) as waited:
                message = await receive()
            if waited.cancelled_caught:
                return await refuse(408, "request_timeout",
                                    f"the request body stopped arriving for {self.read_timeout:g} s")
            if message["type"] == "http.request":
                body_complete = not message.get("more_body", False)
                received += len(message.get("body", b""))
                if received > self.limit:
                    return await refuse(413, "body_too_large", f"the request body is over the limit of {self.limit} bytes")
            return message

        async def guarded_send(message):
            nonlocal started
            if refused:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except Exception:
            if not refused:
                raise


class AdmissionMiddleware:
    def __init__(self, app, capacity: int, admits: Callable[[str], bool]):
        self.app = app
        self.capacity = capacity
        self.admits = admits  # path -> whether its requests count against the capacity
        self.admitted = 0  # one event loop: no lock needed

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or not self.admits(scope.get("path", "")):
            await self.app(scope, receive, send)
            return
        if self.admitted >= self.capacity:
            message = {"more_body": True}
            while message.get("more_body", False):
                message = await receive()
                if message["type"] == "http.disconnect":
                    return
            await send_json_error(send, 503, "busy",
                                  f"the service is processing {self.capacity} requests already; retry shortly",
                                  [(b"retry-after", str(RETRY_AFTER_SECONDS).encode())])
            return
        self.admitted += 1
        released = False

        def release() -> None:
            nonlocal released
            if not released:
                released = True
                self.admitted -= 1

        async def send_and_release(message):
            # Freed before the answer's last byte goes out: a client that sends its next request
            # as soon as it has the answer must find the place free.
            if message["type"] == "http.response.body" and not message.get("more_body", False):
                release()
            await send(message)

        try:
            await self.app(scope, receive, send_and_release)
        finally:
            release()


class SecurityHeadersMiddleware:
    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *SECURITY_HEADERS]}
            await send(message)

        await self.app(scope, receive, send_with_headers)
