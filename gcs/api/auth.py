"""Bearer-token check: with GCS_API_TOKEN set, every request and WebSocket must carry it.

REST calls carry ``Authorization: Bearer TOKEN``. A browser cannot set headers on a WebSocket, so the
telemetry WebSocket also takes ``?token=TOKEN`` (what the web console sends); without either it is closed
with 1008 (policy violation) before it is accepted. The static console itself is public: it holds no data.
"""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request, WebSocket, status


def _valid(header: str | None, token: str) -> bool:
    return header is not None and hmac.compare_digest(header.encode(), f"Bearer {token}".encode())


def require_token(request: Request) -> None:
    token = request.app.state.token
    if token and not _valid(request.headers.get("authorization"), token):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong bearer token",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_allowed(ws: WebSocket) -> bool:
    token = ws.app.state.token
    if not token:
        return True
    query = ws.query_params.get("token")
    return _valid(ws.headers.get("authorization"), token) or (
        query is not None and hmac.compare_digest(query.encode(), token.encode()))
