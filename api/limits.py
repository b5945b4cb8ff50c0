"""Bounds on what a client can make the API hold: request bodies and live streams.

:class:`BodyLimit` is ASGI middleware: a request whose ``Content-Length`` says more than
``max_bytes`` is answered 413 before a byte of its body is read; a body without a length (or
with a wrong one) is read in chunks and answered 413 as soon as it passes ``max_bytes``, so
at most ``max_bytes`` plus one chunk is ever held. The app downstream gets the body as one
message. :class:`StreamSlots` counts the open live streams; past its capacity a new one is
refused (the route answers 503 with ``Retry-After``). Both count what they refuse
(``refused``), which ``/metrics`` reports.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

MAX_BODY_BYTES = 1 << 20  # 1 MiB: the largest inline scenario is a few kB
_WITH_BODY = frozenset({"POST", "PUT", "PATCH", "DELETE"})


class RefusalCount:
    """How many requests a limit refused (shared by the middleware and ``/metrics``)."""

    def __init__(self) -> None:
        self.count = 0


class BodyLimit:
    """413 for request bodies over ``max_bytes`` (see the module docstring)."""

    def __init__(self, app: ASGIApp, max_bytes: int = MAX_BODY_BYTES,
                 refused: RefusalCount | None = None) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.refused = refused or RefusalCount()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in _WITH_BODY:
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_bytes:
            await self._refuse(send)
            return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._refuse(send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> Message:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)

    async def _refuse(self, send: Send) -> None:
        self.refused.count += 1
        body = json.dumps({"detail": f"request body larger than {self.max_bytes} bytes"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


HTTP_METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})


def http_method_label(method: str) -> str:
    """The method as a metric label: a standard one, else ``other`` (labels stay bounded)."""
    return method if method in HTTP_METHODS else "other"


MAX_ERRORS = 20
MAX_MESSAGE_CHARS = 200


def validation_details(errors: Sequence[Any]) -> list[dict[str, Any]]:
    """Pydantic's errors as ``{loc, msg, type}``, without the input (which may be megabytes,
    or a NaN JSON cannot carry): at most :data:`MAX_ERRORS`, messages cut to
    :data:`MAX_MESSAGE_CHARS`."""
    out = []
    for e in list(errors)[:MAX_ERRORS]:
        loc = [p if isinstance(p, int) else str(p)[:64] for p in e.get("loc", ())][:16]
        out.append({"loc": loc, "msg": str(e.get("msg", ""))[:MAX_MESSAGE_CHARS],
                    "type": str(e.get("type", ""))[:64]})
    if len(errors) > MAX_ERRORS:
        out.append({"loc": [], "msg": f"and {len(errors) - MAX_ERRORS} more errors",
                    "type": "too_many_errors"})
    return out


class StreamSlots:
    """At most ``capacity`` live streams at once."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.open = 0
        self.refused = 0

    def acquire(self) -> bool:
        if self.open >= self.capacity:
            self.refused += 1
            return False
        self.open += 1
        return True

    def release(self) -> None:
        self.open = max(0, self.open - 1)



def limit_figures(app: Any) -> dict[str, float]:
    """The refusals and open streams of an app made by :func:`api.app.create_app`."""
    streams: StreamSlots = app.state.streams
    bodies: RefusalCount = app.state.bodies_refused
    return {"bodies_refused": float(bodies.count), "streams_refused": float(streams.refused),
            "streams_open": float(streams.open)}
