"""FastAPI dependencies as ``Annotated`` aliases: the settings, the store, the sources (on ``app.state``),
the current log replay, the token check of changes (:mod:`backend.api.auth`)."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, HTTPException, Request

from backend.api.auth import require_token
from backend.config import Settings
from backend.ingest import ReplaySource, Sources
from backend.store import StateStore


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> StateStore:
    return request.app.state.store


def get_sources(request: Request) -> Sources:
    return request.app.state.sources


def get_replay(sources: Annotated[Sources, Depends(get_sources)]) -> ReplaySource:
    """The current source when it is a log replay; 409 otherwise."""
    replay = sources.replay()
    if replay is None:
        what = "there is no source" if sources.kind is None else f"it is a {sources.kind}: {sources.target}"
        raise HTTPException(409, f"the source is not a log replay ({what}); open one with POST /api/replay")
    return replay


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[StateStore, Depends(get_store)]
SourcesDep = Annotated[Sources, Depends(get_sources)]
ReplayDep = Annotated[ReplaySource, Depends(get_replay)]
TokenDep = Annotated[None, Depends(require_token)]
