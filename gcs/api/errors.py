"""Unhandled errors of the API logged with the request they broke: method, path and client.

An ASGI middleware around the application: what no route or exception handler answered is
logged once, with its traceback, under ``gcs.api.errors`` (the operational log, gcs.oplog), and
answered 500 with a body that says where to look; uvicorn's own traceback, which names no
request, is not printed.
"""

from __future__ import annotations

import logging

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger(__name__)


class LogErrors:
    def __init__(self, app: ASGIApp):
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        started = False

        async def sending(message: Message) -> None:
            nonlocal started
            started = started or message["type"] in ("http.response.start", "websocket.accept")
            await send(message)

        try:
            await self.app(scope, receive, sending)
        except Exception:
            host, port = scope.get("client") or ("?", 0)
            log.exception("unhandled error in %s %s from %s:%s", scope.get("method", "WEBSOCKET"), scope["path"],
                          host, port)
            if started or scope["type"] != "http":
                raise  # too late for a 500 of our own: the server closes the connection
            await JSONResponse({"detail": "internal error: the ground station's log has its cause"}, 500)(
                scope, receive, send)
