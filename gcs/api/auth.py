"""Bearer-token check: with GCS_API_TOKEN set, every request and WebSocket must carry it."""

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
    return not token or _valid(ws.headers.get("authorization"), token) or ws.query_params.get("token") == token
