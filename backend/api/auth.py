"""The API token: changes need it always, viewing when ``Settings.view_needs_token``.

The token is ``Settings.token`` (``WINGBEAT_TOKEN``, else generated at start and printed in the dashboard's
URL, as Jupyter does). A client presents it as ``Authorization: Bearer <token>``; the dashboard also keeps
it in the cookie ``wingbeat-token-<port>`` (SameSite=Strict) so that what it cannot give a header (its
WebSocket, the 3D scene's page and socket) can view a private station. The cookie counts for viewing only:
a change always needs the header, which no other site's page can make a browser send. Missing -> 401,
wrong -> 403; compared in constant time.
"""

from __future__ import annotations

import hmac
from http.cookies import CookieError, SimpleCookie
from typing import Annotated
from urllib.parse import unquote

from fastapi import Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Receive, Scope, Send

from backend.api.guard import host_and_port
from backend.api.problems import refuse
from backend.config import Settings

COOKIE_PREFIX = "wingbeat-token-"  # + the port of the browser's address
VIEW_PREFIXES = ("/api", "/ws", "/viser", "/docs", "/redoc", "/openapi.json")  # all but the dashboard's files
BEARER_CHALLENGE = {"WWW-Authenticate": "Bearer"}
BEARER_SCHEME = HTTPBearer(auto_error=False, description="the API token: WINGBEAT_TOKEN, or the token of the "
                                                          "dashboard URL the server printed at start")
"""The token as OpenAPI declares it (/docs offers "Authorize"); a missing one is for require_token to refuse."""


def bearer(headers: Headers) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header, or None."""
    scheme, _, token = headers.get("authorization", "").partition(" ")
    if scheme.lower() != "bearer":
        return None
    return token.strip() or None


def cookie_token(headers: Headers, scheme: str) -> str | None:
    """The token of the dashboard's cookie for the port the request was sent to (URL-encoded), or None."""
    _, port = host_and_port(headers.get("host", ""), scheme)
    cookies: SimpleCookie = SimpleCookie()
    try:
        cookies.load(headers.get("cookie", ""))
    except CookieError:  # a malformed Cookie header: no token in it
        return None
    morsel = cookies.get(f"{COOKIE_PREFIX}{port}")
    if morsel is None:
        return None
    return unquote(morsel.value) or None


def token_refusal(presented: str | None, token: str) -> tuple[int, str] | None:
    """``(status, detail)`` when ``presented`` is not the station's ``token`` (401 missing, 403 wrong), else
    None; compared in constant time."""
    if presented is None:
        return 401, ("this server needs its API token: Authorization: Bearer <token> (the token of the URL the "
                     "server printed at start, or WINGBEAT_TOKEN)")
    if not hmac.compare_digest(presented.encode(), token.encode()):
        return 403, "the API token is wrong"
    return None


def require_token(request: Request,
                  credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(BEARER_SCHEME)]) -> None:
    """Changes need ``Authorization: Bearer <token>``: 401 without it, 403 with another token."""
    settings: Settings = request.app.state.settings
    refusal = token_refusal(credentials.credentials if credentials else None, settings.token)
    if refusal is not None:
        raise HTTPException(*refusal, headers=BEARER_CHALLENGE)


class PrivateViewGate:
    """ASGI middleware: with ``settings.view_needs_token``, every request under ``VIEW_PREFIXES`` (HTTP and
    WebSocket) needs the token, from the Authorization header or the dashboard's cookie; the dashboard's own
    files stay open (they hold no data). Without it, ``app`` is called directly."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (scope["type"] in ("http", "websocket") and self.settings.view_needs_token
                and scope["path"].startswith(VIEW_PREFIXES)):
            headers = Headers(scope=scope)
            refusal = token_refusal(bearer(headers) or cookie_token(headers, scope["scheme"]), self.settings.token)
            if refusal is not None:
                await refuse(scope, receive, send, *refusal, headers=BEARER_CHALLENGE)
                return
        await self.app(scope, receive, send)
