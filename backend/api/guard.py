"""The station answers only its own pages: one ASGI middleware, before any route, for HTTP and WebSocket.

A web page the operator opens can make the browser send requests to the station; two checks keep it out.

- Host (DNS rebinding): a page of ``evil.example`` whose name is made to resolve to 127.0.0.1 reaches the
  station with ``Host: evil.example``. Every request, HTTP or WebSocket, must name the station by one of
  ``Settings.host_names`` (the bound host, 127.0.0.1, localhost, ::1, ``WINGBEAT_ALLOWED_HOSTS``); else
  421 Misdirected Request.
- Origin (cross-site requests): a browser names the page that makes a request in ``Origin``. A
  state-changing request (any method but GET, HEAD, OPTIONS) and every WebSocket handshake (``/ws/telemetry``,
  ``/viser``) that carries an Origin must come from the station's own origin (the scheme-less host and port
  of the request's Host); else 403. A request without Origin is not a browser's cross-site one (curl, scripts,
  the tests) and passes on to the token check of changes (:mod:`backend.api.auth`).
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from backend.api.problems import refuse
from backend.config import Settings

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})  # requests that change nothing (HTTP semantics)
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}


def host_and_port(authority: str, scheme: str) -> tuple[str, int | None]:
    """``(host, port)`` of a Host header or URL authority ("[::1]:8000" -> ("::1", 8000)), the host in lower
    case and the port defaulted by ``scheme``; ``("", None)`` when it cannot be parsed."""
    try:
        parts = urlsplit(f"//{authority}")
        port = parts.port
    except ValueError:
        return "", None
    return (parts.hostname or ""), (port if port is not None else DEFAULT_PORTS.get(scheme))


def is_same_origin(origin: str, host: str, scheme: str) -> bool:
    """Whether ``origin`` (an Origin header: "http://127.0.0.1:8000", or "null") is the origin of a request
    to ``host`` (its Host header) over ``scheme``."""
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or not parts.netloc:
        return False  # "null" (a sandboxed frame, a file:// page) or a non-web origin
    return host_and_port(parts.netloc, parts.scheme) == host_and_port(host, scheme)


class HostOriginGuard:
    """ASGI middleware refusing requests of a foreign Host (421) and cross-origin changes and WebSocket
    handshakes (403), as the module docstring says; everything else goes on to ``app``."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.host_names = settings.host_names

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        refusal = self.refusal(scope)
        if refusal is None:
            await self.app(scope, receive, send)
        else:
            await refuse(scope, receive, send, *refusal)

    def refusal(self, scope: Scope) -> tuple[int, str] | None:
        """``(status, detail)`` of why the request of ``scope`` is refused, or None when it may pass."""
        headers = Headers(scope=scope)
        host = headers.get("host", "")
        name, _ = host_and_port(host, scope["scheme"])
        if name not in self.host_names:
            return 421, (f"this station does not answer to the host {host!r}; it answers to "
                         f"{', '.join(sorted(self.host_names))} (more with WINGBEAT_ALLOWED_HOSTS)")
        origin = headers.get("origin")
        changes = scope["type"] == "websocket" or scope["method"] not in SAFE_METHODS
        if origin is not None and changes and not is_same_origin(origin, host, scope["scheme"]):
            what = "WebSocket" if scope["type"] == "websocket" else scope["method"]
            return 403, f"a {what} request from the page {origin!r} is refused: only the station's own pages may " \
                        "change it or stream from it"
        return None
