"""Bearer-token check: with GCS_API_TOKEN set, every request and WebSocket must carry it.

REST calls carry ``Authorization: Bearer TOKEN`` (the scheme in any case, as RFC 7235 has it); the
OpenAPI schema declares it. A browser cannot set headers on a WebSocket, so the telemetry WebSocket
also takes ``?token=TOKEN`` (what the web console sends); without either it is closed with 1008
(policy violation) before it is accepted. The static console itself is public: it holds no data.
A token for a public bind must be strong (:func:`check_token`).
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

MIN_PUBLIC_TOKEN = 16  # characters: `openssl rand -hex 16` gives 32
bearer = HTTPBearer(auto_error=False, description="GCS_API_TOKEN; required when the station has one")


def check_token(token: str | None, public: bool) -> None:
    """Refuse a token no client could send (blank, with whitespace) and, for a public bind, a short one."""
    if token is None:
        return
    if not token.strip() or any(c.isspace() for c in token):
        raise SystemExit("GCS_API_TOKEN is blank or holds whitespace: use letters, digits and punctuation")
    if public and len(token) < MIN_PUBLIC_TOKEN:
        raise SystemExit(f"GCS_API_TOKEN has {len(token)} characters: a public bind needs at least "
                         f"{MIN_PUBLIC_TOKEN} (e.g. `openssl rand -hex 16`)")


def _same(given: str | None, token: str) -> bool:
    return given is not None and hmac.compare_digest(given.encode(), token.encode())


async def require_token(request: Request,
                        credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> None:
    token = request.app.state.token
    if token and not _same(credentials.credentials if credentials else None, token):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED, "missing or wrong bearer token",
                            headers={"WWW-Authenticate": "Bearer"})


def websocket_allowed(ws: WebSocket) -> bool:
    token = ws.app.state.token
    if not token:
        return True
    scheme, _, given = (ws.headers.get("authorization") or "").partition(" ")
    return (scheme.lower() == "bearer" and _same(given.strip(), token)) or _same(ws.query_params.get("token"), token)
