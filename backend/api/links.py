"""The source of telemetry: connect a MAVLink link (replacing the current source), disconnect, read it."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from backend.api import schemas
from backend.api.deps import SourcesDep, TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.link.spec import LINK_URL_PATTERN, LinkOpenError, LinkSpecError

router = APIRouter(prefix="/api/links", responses=PROBLEM_RESPONSES)


class LinkRequest(BaseModel):
    """A MAVProxy-style link URL: udpin:0.0.0.0:14550, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:.., /dev/..:BAUD."""

    model_config = ConfigDict(strict=True)

    url: str = Field(min_length=1, max_length=300, json_schema_extra={"pattern": LINK_URL_PATTERN},
                     examples=["udpin:0.0.0.0:14550", "tcp:127.0.0.1:5760", "/dev/ttyUSB0:57600"])


@router.get("", response_model=schemas.LinkAnswer)
def current(sources: SourcesDep) -> dict[str, Any]:
    """The current source's health, or {"link": null}."""
    return {"link": sources.health()}


@router.post("", status_code=201, response_model=schemas.LinkAnswer,
             responses={503: {"model": Problem, "description": "the link cannot be opened"}})
async def connect(body: LinkRequest, sources: SourcesDep, _: TokenDep) -> dict[str, Any]:
    """Replace the source by a live link to ``url``; 422 for a bad URL, 503 when it cannot be opened."""
    try:
        await run_in_threadpool(sources.connect, body.url)
    except LinkSpecError as exc:
        raise HTTPException(422, str(exc)) from exc
    except LinkOpenError as exc:
        raise HTTPException(503, str(exc)) from exc
    return {"link": sources.health()}


@router.delete("", response_model=schemas.Disconnected)
async def disconnect(sources: SourcesDep, _: TokenDep) -> dict[str, bool]:
    """Stop the current source; ``disconnected`` is False when there was none."""
    return {"disconnected": await run_in_threadpool(sources.disconnect)}
