"""Unhandled errors of the API logged with the request they broke: method, path and client.

An ASGI middleware, the outermost of the application's own: what no route or exception handler
answered is logged once under ``gcs.station.api.errors`` (the operational log, gcs.station.oplog) with its
innermost frames, and answered 500 with a body that says where to look. It is never raised on to
uvicorn, whose traceback names no request and prints every frame (a recursion 700 calls deep:
thousands of lines).
"""

from __future__ import annotations

import logging
import traceback

from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

log = logging.getLogger(__name__)
TRACEBACK_FRAMES = 12  # the innermost frames a 500 logs: a recursion's thousands say nothing more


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
        except Exception as exc:
            client = ":".join(map(str, scope.get("client") or ("?",)))
            frames = "".join(traceback.format_exception(exc, limit=-TRACEBACK_FRAMES)).rstrip()
            log.error("unhandled error in %s %s from %s: %s: %s\n%s", scope.get("method", "WEBSOCKET"),
                      scope["path"], client, type(exc).__name__, exc, frames)
            if scope["type"] == "http" and not started:
                await JSONResponse({"detail": f"internal error ({type(exc).__name__}): the ground station's log "
                                              "has its cause"}, 500)(scope, receive, send)
