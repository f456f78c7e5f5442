"""The wire format: one pydantic model per answer of every route (``response_model``/return type), the one
place where the JSON the station sends is declared. The OpenAPI document (``app.openapi()``, written to
``frontend/openapi.json`` by ``wingbeat openapi``) is made from these, and the dashboard's TypeScript types
(``frontend/src/generated/api.ts``, openapi-typescript) from it: a field added here reaches the dashboard's
types at the next build; ``tests/backend/test_openapi_types.py`` fails when either drifts.

Conventions, for every module that adds routes:

- A model per answer, named for what it is (``Flight``, ``ImportJob``, ``ReplayStatus``), subclassing
  :class:`Wire`; the route declares it as its return type (or ``response_model=``) and returns a dict or the
  model. Fields are exactly the JSON the dashboard reads: what a model leaves out is dropped from the answer.
- A field that may be null is ``X | None`` without a default (required, nullable), as the handler always
  sends it; a field sent only sometimes has a default.
- Error answers are problems (:mod:`backend.api.problems`): declare each status a route answers with
  ``responses={404: {"model": Problem, "description": "..."}}`` (``FieldsProblem`` for errors per field);
  the document declares every 4xx/5xx answer as ``application/problem+json`` (:mod:`backend.openapi`).
- Request constraints the handler checks (patterns, lengths, ranges) go into the request model or the
  ``Query``/``Path`` declaration too, so that the document tells clients (and schemathesis) what is refused.

Sections below: common, telemetry, links, commands, params, replay and logs, flights (library, imports,
runs, series), and any new module's own section (review, review scene, ...).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Wire(BaseModel):
    """Base of every answer model: fields by name, no extra fields accepted when parsing one (tests)."""

    model_config = ConfigDict(extra="forbid")


# --- common ---------------------------------------------------------------------------------------------


# --- telemetry (backend/api/telemetry.py) --------------------------------------------------------------


# --- links (backend/api/links.py) ----------------------------------------------------------------------


# --- commands (backend/api/commands.py) ----------------------------------------------------------------


# --- params (backend/api/params.py) --------------------------------------------------------------------


# --- replay and logs (backend/api/replay.py) -----------------------------------------------------------


# --- flights (backend/api/flights.py) ------------------------------------------------------------------


# --- review (backend/api/review.py) --------------------------------------------------------------------


# --- review scene (backend/api/review_scene.py) --------------------------------------------------------
