"""JSON problem bodies ``{status, title, detail}`` (RFC 9457 style) for every error; never a stack trace.
Middleware refuses a request, HTTP or a WebSocket handshake, with :func:`refuse`."""

from __future__ import annotations

import functools
import logging
import re
from collections.abc import Mapping
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import Receive, Scope, Send

log = logging.getLogger(__name__)

PROBLEM_MEDIA_TYPE = "application/problem+json"


class Problem(BaseModel):
    """An error: HTTP status, a short title (the status phrase), a human-readable detail."""

    status: int
    title: str
    detail: str


class FieldProblem(BaseModel):
    """What is wrong with one field of a request's body (``field``: its path, e.g. ``attitude.kp``)."""

    field: str
    message: str


class FieldsProblem(BaseModel):
    """An error about several fields of a request's body: ``detail`` lists each with its message."""

    status: int
    title: str
    detail: list[FieldProblem]


def problem(status: int, detail: str | list[dict[str, str]], title: str | None = None,
            headers: Mapping[str, str] | None = None) -> JSONResponse:
    """A problem response; ``title`` defaults to the status phrase; ``detail`` is text, or a list of
    ``{"field", "message"}`` (:class:`FieldsProblem`) for errors per field."""
    title = title or HTTPStatus(status).phrase
    body = (Problem(status=status, title=title, detail=detail) if isinstance(detail, str)
            else FieldsProblem(status=status, title=title, detail=[FieldProblem(**d) for d in detail]))
    return JSONResponse(body.model_dump(), status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def _field_list(detail: object) -> bool:
    return isinstance(detail, list) and all(isinstance(d, dict) and set(d) == {"field", "message"} for d in detail)


WEBSOCKET_POLICY_VIOLATION = 1008  # close code of a refused handshake where no HTTP answer can be sent


async def refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str,
                 headers: Mapping[str, str] | None = None) -> None:
    """Answer an HTTP request, or a WebSocket handshake before it is accepted, with a problem. A handshake
    gets the problem as its HTTP answer where the server offers that (ASGI's WebSocket denial response);
    elsewhere it is closed with 1008 (the client sees 403)."""
    if scope["type"] == "websocket" and "websocket.http.response" not in scope.get("extensions", {}):
        await send({"type": "websocket.close", "code": WEBSOCKET_POLICY_VIOLATION, "reason": detail[:120]})
        return
    await problem(status, detail, headers=headers)(scope, receive, send)


def _validation_detail(exc: RequestValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(x) for x in err.get("loc", ()))
        parts.append(f"{where}: {err.get('msg', 'invalid')}")
    return "; ".join(parts) or "invalid request"


API_PREFIX = "/api/"
_HTTP_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


@functools.lru_cache(maxsize=256)
def _template(path: str) -> re.Pattern[str]:
    """The regex of an OpenAPI path template ("/api/flights/{flight_id}")."""
    parts = re.split(r"(\{[^}]*\})", path)
    return re.compile("".join(("[^/]+" if p.startswith("{") else re.escape(p)) for p in parts))


def documented_methods(request: Request) -> list[str] | None:
    """The methods the API document declares at the request's path (a path without parameters before the
    templates it also matches: /api/params/batch is not /api/params/{name}), or None when it declares none."""
    paths = request.app.openapi().get("paths", {})
    found = [t for t in paths if _template(t).fullmatch(request.url.path)]
    found = [t for t in found if "{" not in t] or found
    if not found:
        return None
    return sorted({m.upper() for t in found for m in paths[t] if m in _HTTP_METHODS})


def allowed_methods(request: Request) -> str:
    """``Allow`` of a 405: the methods the API document declares at the request's path, else (the dashboard's
    files, mounted at ``/``) "GET, HEAD". (Starlette names the methods of one route only, its static files
    none.)"""
    return ", ".join(documented_methods(request) or ("GET", "HEAD"))


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    headers = dict(exc.headers or {})
    if exc.status_code in (404, 405) and request.url.path.startswith(API_PREFIX):
        # With the dashboard built, its files are mounted at "/" and take every request no route takes fully:
        # a method the path does not answer reaches them (their 404 or 405), and so does a path whose
        # parameters convert to no route (/api/flights/abc). The API document says which it was.
        methods = documented_methods(request)
        answered = methods is None or request.method in methods or (request.method == "HEAD" and "GET" in methods)
        if not answered:
            headers["Allow"] = ", ".join(methods)
            return problem(405, f"{request.method} is not a method of {request.url.path}; it answers "
                                f"{headers['Allow']}", headers=headers)
        if exc.status_code == 405:  # a method of the path whose parameters name nothing, or no such path
            return problem(404, f"no resource at {request.url.path}")
    if exc.status_code == 405:
        headers["Allow"] = allowed_methods(request)
        detail = exc.detail if exc.detail != HTTPStatus.METHOD_NOT_ALLOWED.phrase else (
            f"{request.method} is not a method of {request.url.path}; it answers {headers['Allow']}")
        return problem(405, detail, headers=headers)
    if _field_list(exc.detail):  # errors per field (HTTPException(422, [{"field", "message"}, ...]))
        return problem(exc.status_code, exc.detail, headers=headers)
    detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
    if exc.status_code == 404 and detail == HTTPStatus.NOT_FOUND.phrase:
        detail = f"no resource at {request.url.path}"
    return problem(exc.status_code, detail, headers=headers)


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    return problem(422, _validation_detail(exc))


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path)
    return problem(500, "unexpected server error; see the server log")


def install_problem_handlers(app: FastAPI) -> None:
    """Answer HTTP errors, validation errors and unexpected exceptions with problem bodies."""
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(Exception, _unexpected)


PROBLEM_RESPONSES = {422: {"model": Problem, "description": "invalid request"},
                     404: {"model": Problem, "description": "not found"}}
"""OpenAPI ``responses=`` of routes that answer with problems (each 4xx / 5xx is declared with the problem
media type in the document: :mod:`backend.openapi`)."""
