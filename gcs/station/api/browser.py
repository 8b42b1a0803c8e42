"""Browser-safe requests: a web page the operator opens elsewhere cannot drive or read the station.

Two checks on every request and WebSocket, before any route (docs/api.md says why they suffice
without a token):

- **Host** must name this station (its bind address, loopback names, ``api.allowed_hosts``): a page
  whose DNS name is rebound to 127.0.0.1 sends its own name, and is refused (400).
- **Origin**, where a browser sends one, must be this station's own for anything that changes state
  (every method but GET, HEAD, OPTIONS) and for the telemetry WebSocket, which a page of any origin
  may open; ``Sec-Fetch-Site`` likewise, for browsers that leave Origin out. A cross-site form post,
  ``fetch`` or WebSocket is refused (403, or close 1008). Clients that are not browsers (curl, httpx,
  scripts) send neither header and pass.

The third part, content types, is gcs.station.api.documents': no body a page can send without a CORS
preflight (text/plain, forms) is parsed.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.responses import JSONResponse

SAFE_METHODS = {"GET", "HEAD", "OPTIONS"}
SAME_SITE = {"same-origin", "none"}  # none: typed in the address bar, a bookmark


def host_name(host: str) -> str:
    """The name of a Host header (``[::1]:8600`` -> ``::1``), lower case."""
    try:
        return (urlsplit(f"//{host}").hostname or "").lower()
    except ValueError:  # a malformed port or bracket
        return ""


class BrowserGuard:
    """ASGI middleware; ``allowed_hosts`` None: any Host (a wildcard bind: the token protects it)."""

    def __init__(self, app, allowed_hosts: list[str] | None):
        self.app = app
        self.allowed = None if allowed_hosts is None else {h.lower() for h in allowed_hosts}

    def problem(self, scope) -> tuple[int, str] | None:
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        if self.allowed is not None and host_name(host) not in self.allowed:
            return 400, (f"Host {host!r} is not a name of this station (allowed: {', '.join(sorted(self.allowed))}; "
                         "add it to api.allowed_hosts)")
        if scope["type"] == "http" and scope["method"] in SAFE_METHODS:
            return None
        origin, site = headers.get("origin"), headers.get("sec-fetch-site")
        if origin is not None and urlsplit(origin).netloc.lower() != host.lower():
            return 403, f"cross-origin request from {origin!r} refused: only this station's own console may send it"
        if site is not None and site not in SAME_SITE:
            return 403, f"cross-site request refused (Sec-Fetch-Site: {site})"
        return None

    async def __call__(self, scope, receive, send):
        found = self.problem(scope) if scope["type"] in ("http", "websocket") else None
        if found is None:
            return await self.app(scope, receive, send)
        status, why = found
        if scope["type"] == "websocket":
            await receive()  # websocket.connect
            await send({"type": "websocket.close", "code": 1008, "reason": why[:120]})  # a close reason: 123 bytes
            return
        await JSONResponse({"detail": why}, status_code=status)(scope, receive, send)
