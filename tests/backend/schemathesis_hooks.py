"""schemathesis hooks of tests/backend/test_api_conformance.py (loaded by the CLI from SCHEMATHESIS_HOOKS): what
a valid request is where JSON Schema cannot say it. A positive (schema-valid) replay upload is a real log,
the file of WINGBEAT_CONFORMANCE_LOG (the schema can only say "bytes"); a positive series or phase window
has ``t1 > t0`` (one parameter bounded by another); a positive re-estimation's settings are ones the
estimator's own checks pass (their ranges and the checks between fields are the dataclasses' __post_init__,
which no schema holds: {} or one gain changed). Negative cases are left as generated."""

from __future__ import annotations

import os
from pathlib import Path

import schemathesis

LOG = Path(os.environ["WINGBEAT_CONFORMANCE_LOG"]).read_bytes()


def _positive(case: schemathesis.Case) -> bool:
    return case.meta is not None and case.meta.generation.mode.is_positive


@schemathesis.hook
def map_case(context: schemathesis.HookContext, case: schemathesis.Case) -> schemathesis.Case:
    if not _positive(case):
        return case
    if case.operation.path == "/api/replay/upload" and isinstance(case.body, bytes | bytearray | str):
        case.body = LOG
    if case.operation.path == "/api/flights/{flight_id}/runs" and case.method.upper() == "POST":
        case.body = {"settings": VALID_SETTINGS[len(str(case.body)) % len(VALID_SETTINGS)]}
    if case.operation.path in WINDOWED and case.query:
        t0, t1 = _number(case.query.get("t0")), _number(case.query.get("t1"))
        if t0 is not None and t1 is not None and not t1 > t0:
            case.query = {**case.query, "t1": t0 + 1.0}
    return case


VALID_SETTINGS = ({}, {"attitude": {"kp": 0.5}})
WINDOWED = ("/api/flights/{flight_id}/series", "/api/flights/{flight_id}/phase")


def _number(value: object) -> float | None:
    """A query value as the server reads it (a number, or its text), else None."""
    if isinstance(value, bool):
        return None
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
