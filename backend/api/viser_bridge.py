"""/viser/: the 3D scene through the server's own port, a byte bridge to viser's port on 127.0.0.1.

- ``GET /viser/{path}`` -> ``GET http://127.0.0.1:<viser port>/{path}`` (httpx, streamed, status,
  content-type and content-encoding kept). ``GET /viser`` redirects to ``/viser/`` so the page's relative
  URLs resolve under ``/viser/``.
- WebSocket ``/viser/`` and ``/viser/{path}`` -> ``ws://127.0.0.1:<viser port>/{path}``: the client's
  subprotocols (viser asks for ``viser-v<version>``) are passed on and the one viser picks is accepted;
  messages are relayed both ways as they are (bytes or text); when either side closes, so does the other.

The viser port is read from ``app.state.scene`` (a :class:`~backend.scene.SceneController`).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging

import httpx
import websockets
from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import RedirectResponse, StreamingResponse
from starlette.background import BackgroundTask
from starlette.websockets import WebSocketState

log = logging.getLogger(__name__)

router = APIRouter(include_in_schema=False)

FORWARDED_HEADERS = ("content-type", "content-encoding", "content-length", "cache-control")


def _viser_port(app: object) -> int:
    scene = getattr(app.state, "scene", None)  # type: ignore[attr-defined]
    if scene is None:
        raise RuntimeError("the 3D scene is not running")
    return scene.port


@router.get("/viser")
async def viser_root() -> RedirectResponse:
    return RedirectResponse("/viser/", status_code=307)


@router.get("/viser/{path:path}")
async def viser_http(path: str, request: Request) -> StreamingResponse:
    """One GET to viser's HTTP server, streamed back with its status and content headers."""
    url = f"http://127.0.0.1:{_viser_port(request.app)}/{path}"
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


@router.websocket("/viser")  # viser's client opens ws://host:port/viser (the page URL without its slash)
@router.websocket("/viser/")
@router.websocket("/viser/{path:path}")
async def viser_ws(websocket: WebSocket, path: str = "") -> None:
    """Relay one WebSocket to viser's, both ways, until either side closes."""
    url = f"ws://127.0.0.1:{_viser_port(websocket.app)}/{path}"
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
