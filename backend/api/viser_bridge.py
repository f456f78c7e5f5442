"""The 3D scenes through the server's own port: a byte bridge to each viser server on 127.0.0.1.

Two scenes (``SCENES``: prefix -> the ``app.state`` attribute holding it), served by the same routes:
``/viser/`` the live scene (:class:`~backend.scene.SceneController`, ``app.state.scene``) and
``/viser-review/`` the flight review's (:class:`~backend.scene.review.ReviewScene`,
``app.state.review_scene``). For each prefix P:

- ``GET /P/{path}`` -> ``GET http://127.0.0.1:<that viser's port>/{path}`` (httpx, streamed, status,
  content-type and content-encoding kept). ``GET /P`` redirects to ``/P/`` so the page's relative URLs
  resolve under it.
- WebSocket ``/P``, ``/P/`` and ``/P/{path}`` -> ``ws://127.0.0.1:<port>/{path}`` (viser's client opens the
  page URL without its slash): the client's subprotocols (viser asks for ``viser-v<version>``) are passed on
  and the one viser picks is accepted; messages are relayed both ways as they are (bytes or text); when
  either side closes, so does the other.

A scene that is not running answers 503 (HTTP) or closes the socket with 1011.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import RedirectResponse, StreamingResponse
from starlette.background import BackgroundTask
from starlette.websockets import WebSocketState

log = logging.getLogger(__name__)

SCENES = {"/viser": "scene", "/viser-review": "review_scene"}
"""URL prefix of each bridged scene -> the ``app.state`` attribute holding it (anything with a ``port``)."""

FORWARDED_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control")


def _viser_port(app: object, attr: str) -> int | None:
    scene = getattr(app.state, attr, None)  # type: ignore[attr-defined]
    return None if scene is None else scene.port


async def _relay_http(port: int | None, path: str, request: Request) -> StreamingResponse:
    """One GET to viser's HTTP server, streamed back with its status and content headers."""
    if port is None:
        raise HTTPException(503, "this 3D scene is not running")
    url = f"http://127.0.0.1:{port}/{path}"
    client = httpx.AsyncClient()
    headers = {k: v for k, v in request.headers.items() if k.lower() in ("accept", "accept-encoding")}
    upstream = await client.send(client.build_request("GET", url, params=request.query_params, headers=headers),
                                 stream=True)

    async def close() -> None:
        await upstream.aclose()
        await client.aclose()

    kept = {k: v for k, v in upstream.headers.items() if k.lower() in FORWARDED_HEADERS}
    return StreamingResponse(upstream.aiter_raw(), status_code=upstream.status_code, headers=kept,
                             background=BackgroundTask(close))


async def _relay_ws(port: int | None, path: str, websocket: WebSocket) -> None:
    """Relay one WebSocket to viser's, both ways, until either side closes."""
    if port is None:
        await websocket.close(code=1011, reason="this 3D scene is not running")
        return
    url = f"ws://127.0.0.1:{port}/{path}"
    offered = list(websocket.scope.get("subprotocols") or [])
    try:
        upstream = await websockets.connect(url, subprotocols=offered or None,  # type: ignore[arg-type]
                                            max_size=None, compression=None, open_timeout=10)
    except (TimeoutError, OSError, websockets.exceptions.WebSocketException) as exc:
        log.warning("viser's WebSocket %s cannot be reached: %r", url, exc)
        await websocket.close(code=1011, reason="the 3D scene server is not reachable")
        return
    await websocket.accept(subprotocol=upstream.subprotocol)

    async def to_viser() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    async def to_client() -> None:
        async for data in upstream:
            if isinstance(data, bytes):
                await websocket.send_bytes(data)
            else:
                await websocket.send_text(data)

    tasks = [asyncio.create_task(to_viser()), asyncio.create_task(to_client())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect,
                                     websockets.exceptions.ConnectionClosed, RuntimeError):
                await task
        await upstream.close()
        if websocket.client_state is WebSocketState.CONNECTED:
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close()


def scene_router(prefix: str, attr: str) -> APIRouter:
    """The bridge's routes for the scene at ``app.state.<attr>`` under ``prefix`` (module docstring)."""
    bridge = APIRouter(include_in_schema=False)

    @bridge.get(prefix)
    async def root() -> RedirectResponse:
        return RedirectResponse(f"{prefix}/", status_code=307)

    @bridge.get(f"{prefix}/{{path:path}}")
    async def http(path: str, request: Request) -> StreamingResponse:
        return await _relay_http(_viser_port(request.app, attr), path, request)

    @bridge.websocket(prefix)
    @bridge.websocket(f"{prefix}/")
    @bridge.websocket(f"{prefix}/{{path:path}}")
    async def ws(websocket: WebSocket, path: str = "") -> None:
        await _relay_ws(_viser_port(websocket.app, attr), path, websocket)

    return bridge


router = APIRouter(include_in_schema=False)
for _prefix, _attr in SCENES.items():
    router.include_router(scene_router(_prefix, _attr))
