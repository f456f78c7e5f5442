"""The flight review's 3D scene over HTTP: pose it at the review's cursor, read what it shows.

    PUT /api/review/scene {"flight_id", "run", "t", "color_by"}   show that flight run at t (s, log time)
                                                                 coloured by "mode" | "error" | "track"
                                                                 (token); what is drawn now
    GET /api/review/scene                                        what is drawn now

The scene itself is viser's page at ``/viser-review/`` (:mod:`backend.api.viser_bridge`), drawn by
:class:`backend.scene.review.ReviewScene`: the whole trajectories of ours, onboard and GPS, the vehicle posed
by our attitude at the states sample at or before ``t`` and the onboard ghost there. The answer
(:class:`backend.api.schemas.ReviewSceneState`) says which sample was drawn (``pose.t``, ``pose.index``) and
the attitudes, position, mode and error there, the colouring with its legend, the points of each track, and
whether a GPS track is drawn (``has_gps``; ``gps_note`` says why not).

Posing the scene changes what every viewer of ``/viser-review/`` sees, so it is a change and needs the token,
as seeking a replay does (:mod:`backend.api.replay`). 404 for a flight or run the library does not have (or a
run that failed), 409 for a ``t`` outside the run's states (the request is right, the flight is in the way,
as a replay's seek), 422 for a bad body, 503 without a library or a scene.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool

from backend.api import schemas
from backend.api.deps import TokenDep
from backend.api.flights import IntakeDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.flights.library import FlightNotFound, RunNotFound
from backend.scene.review import ReviewDataError, ReviewScene, TimeOutside

router = APIRouter(responses=PROBLEM_RESPONSES)

SCENE_PAGE = "/viser-review/"
UNAVAILABLE = {503: {"model": Problem, "description": "no flight library, or the review scene is not running"}}
NOT_FOUND = {404: {"model": Problem, "description": "no such flight or run (or the run failed)"}}
OUTSIDE = {409: {"model": Problem, "description": "t is outside the flight run's states"}}


def get_review_scene(request: Request) -> ReviewScene:
    """The server's review scene; 503 when it is not running."""
    scene = getattr(request.app.state, "review_scene", None)
    if scene is None:
        raise HTTPException(503, "the review's 3D scene is not running")
    return scene


ReviewSceneDep = Annotated[ReviewScene, Depends(get_review_scene)]


def _answer(state: dict[str, Any]) -> dict[str, Any]:
    return {**state, "scene": SCENE_PAGE}


@router.get("/api/review/scene", response_model=schemas.ReviewSceneState, responses=UNAVAILABLE)
def review_scene_state(scene: ReviewSceneDep) -> dict[str, Any]:
    """What the review scene shows now (flight_id and pose null until a flight is shown)."""
    return _answer(scene.state())


@router.put("/api/review/scene", response_model=schemas.ReviewSceneState,
            responses={**NOT_FOUND, **OUTSIDE, **UNAVAILABLE})
async def pose_review_scene(body: schemas.ReviewSceneRequest, scene: ReviewSceneDep, intake: IntakeDep,
                            _: TokenDep) -> dict[str, Any]:
    """Show flight ``flight_id``'s run ``run`` coloured by ``color_by``, posed at ``t``; what is drawn now."""
    try:
        state = await run_in_threadpool(scene.show, intake.library, body.flight_id, body.run, body.t, body.color_by)
    except (FlightNotFound, RunNotFound) as exc:
        raise HTTPException(404, str(exc)) from exc
    except ReviewDataError as exc:
        raise HTTPException(404, str(exc)) from exc
    except TimeOutside as exc:
        raise HTTPException(409, str(exc)) from exc
    except ValueError as exc:
        raise HTTPException(422, str(exc)) from exc
    return _answer(state)
