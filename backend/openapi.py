"""The station's OpenAPI document: FastAPI's, with every error answer declared as it is sent, and the CLI that
writes it to the file the dashboard's types are generated from.

    python -m backend.openapi -o frontend/openapi.json      (make openapi)

:func:`install_openapi` makes ``app.openapi()`` return FastAPI's document with:

- every 4xx / 5xx answer (and ``default``) as ``application/problem+json`` with the schema its route declares
  (``Problem``, or ``FieldsProblem`` for errors per field, :mod:`backend.api.problems`), never
  ``application/json``; FastAPI's own ``HTTPValidationError`` replaced by ``Problem`` (the server answers a
  validation error with a problem too);
- 401 and 403 on every operation that needs the API token (those that declare the bearer scheme), 400 on
  every one that takes a body (one that cannot be decoded);
- the models of :data:`backend.api.schemas.EXTRA_SCHEMAS` (the WebSocket's frame) among its schemas, so that
  the dashboard's types of what no route answers come from the same document.

The document is committed as ``frontend/openapi.json``; the dashboard's build generates
``frontend/src/generated/api.ts`` from it (openapi-typescript), and ``tests/backend/test_openapi_types.py``
fails when either differs from what the code makes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from fastapi import FastAPI
from pydantic.json_schema import models_json_schema

from backend.api.problems import PROBLEM_MEDIA_TYPE, FieldsProblem, Problem
from backend.api.schemas import EXTRA_SCHEMAS

REF = "#/components/schemas/{model}"
PROBLEM_REF = REF.format(model="Problem")
FASTAPI_VALIDATION = ("HTTPValidationError", "ValidationError")
TOKEN_REFUSALS = {"401": "no API token (Authorization: Bearer <token>)", "403": "a wrong API token"}
HTTP_METHODS = ("get", "put", "post", "delete", "options", "head", "patch", "trace")


def _is_error(status: str) -> bool:
    return status == "default" or status[:1] in ("4", "5")


def _problem_content(response: dict[str, Any]) -> dict[str, Any]:
    """The ``content`` of an error answer: its declared schema under the problem media type."""
    content = response.get("content") or {}
    schema = next((media.get("schema") for media in content.values() if media.get("schema")), None)
    if schema is None or schema.get("$ref", "").rsplit("/", 1)[-1] in FASTAPI_VALIDATION:
        schema = {"$ref": PROBLEM_REF}
    return {PROBLEM_MEDIA_TYPE: {"schema": schema}}


def _mentions(node: Any, name: str) -> bool:
    if isinstance(node, dict):
        return node.get("$ref") == REF.format(model=name) or any(_mentions(v, name) for v in node.values())
    if isinstance(node, list):
        return any(_mentions(v, name) for v in node)
    return False


def problem_document(doc: dict[str, Any]) -> dict[str, Any]:
    """``doc`` (FastAPI's document) with the changes of the module docstring, in place; returned."""
    schemas = doc.setdefault("components", {}).setdefault("schemas", {})
    for path_item in doc.get("paths", {}).values():
        for method, operation in path_item.items():
            if method not in HTTP_METHODS:
                continue
            responses = operation.setdefault("responses", {})
            if operation.get("security"):
                for status, description in TOKEN_REFUSALS.items():
                    responses.setdefault(status, {"description": description})
            if "requestBody" in operation:
                responses.setdefault("400", {"description": "a body that cannot be read (FastAPI: \"There was an "
                                                            "error parsing the body\")"})
            for status, response in responses.items():
                if _is_error(status):
                    response["content"] = _problem_content(response)
            operation["responses"] = dict(sorted(responses.items()))
    _, defs = models_json_schema([(m, "serialization") for m in (Problem, FieldsProblem, *EXTRA_SCHEMAS)],
                                     ref_template=REF)
    for name, schema in defs.get("$defs", {}).items():
        schemas.setdefault(name, schema)
    for name in FASTAPI_VALIDATION:
        if name in schemas and not _mentions({k: v for k, v in doc.items() if k != "components"}, name) \
                and not _mentions({k: v for k, v in schemas.items() if k not in FASTAPI_VALIDATION}, name):
            del schemas[name]
    doc["components"]["schemas"] = dict(sorted(schemas.items()))
    return doc


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` answer :func:`problem_document` of FastAPI's document (made once)."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = problem_document(FastAPI.openapi(app))
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def document() -> dict[str, Any]:
    """The station's document (of an app made with the default settings; no server is started)."""
    from backend.app import create_app
    from backend.config import Settings

    return create_app(Settings(token="openapi-document")).openapi()


def document_text() -> str:
    """:func:`document` as the committed file holds it: indented JSON, keys in the document's order."""
    return json.dumps(document(), indent=2, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m backend.openapi", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, help="file to write (default: stdout)")
    args = parser.parse_args(argv)
    text = document_text()
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
