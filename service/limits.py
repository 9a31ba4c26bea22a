"""Request body limit as pure ASGI middleware: a declared Content-Length over the limit is refused
before anything is read, and a streamed (chunked) body is counted as it arrives and refused as soon
as it passes the limit; the rest is never read. The answer is a 413 JSON error."""
from __future__ import annotations

import json


def _error_body(code: str, detail: str) -> bytes:
    return json.dumps({"error": code, "detail": detail}).encode()


async def send_json_error(send, status: int, code: str, detail: str) -> None:
    body = _error_body(code, detail)
    await send({
        "type": "http.response.start",
        "status": status,
        "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                    (b"connection", b"close")],
    })
    await send({"type": "http.response.body", "body": body})


class BodyLimitMiddleware:
    def __init__(self, app, max_body_bytes: int):
        self.app = app
        self.limit = max_body_bytes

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

        async def counting_receive():
            nonlocal received, refused
            if refused:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    refused = True
                    if not started:
                        await send_json_error(send, 413, "body_too_large",
                                              f"the request body is over the limit of {self.limit} bytes")
                    # To the app the client has gone; whatever it answers now is dropped below.
                    return {"type": "http.disconnect"}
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
