"""One wire format: the committed API document (frontend/openapi.json) is the app's, the dashboard's TypeScript
types (frontend/src/generated/api.ts) are what openapi-typescript makes of it, every route declares its
answer, and errors are declared as the problems they are."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from backend.api.problems import PROBLEM_MEDIA_TYPE
from backend.app import create_app
from backend.config import Settings
from backend.openapi import document, document_text

REPO = Path(__file__).resolve().parents[2]
FRONTEND = REPO / "frontend"
DOCUMENT = FRONTEND / "openapi.json"
GENERATED = FRONTEND / "src" / "generated" / "api.ts"
REGENERATE = "run `make openapi` (python -m backend.openapi -o frontend/openapi.json, then npm run gen:api)"


def api_routes(routes: list) -> list[APIRoute]:
    """The APIRoutes of ``routes``, those of included routers too (FastAPI keeps those as branches)."""
    found: list[APIRoute] = []
    for route in routes:
        if isinstance(route, APIRoute):
            found.append(route)
        elif hasattr(route, "original_router"):
            found += api_routes(route.original_router.routes)
    return found


@pytest.fixture(scope="module")
def doc() -> dict:
    return document()


def test_the_committed_document_is_the_apps(doc):
    committed = json.loads(DOCUMENT.read_text(encoding="utf-8"))
    assert committed == doc, f"frontend/openapi.json differs from app.openapi(): {REGENERATE}"
    assert DOCUMENT.read_text(encoding="utf-8") == document_text(), f"frontend/openapi.json is not as written: " \
                                                                    f"{REGENERATE}"


def test_the_generated_types_are_openapi_typescripts(tmp_path):
    if shutil.which("npx") is None or shutil.which("node") is None:
        pytest.skip("node / npx is not installed: the dashboard's generated types cannot be checked")
    if not (FRONTEND / "node_modules" / ".bin" / "openapi-typescript").exists():
        pytest.skip("frontend/node_modules has no openapi-typescript (run npm ci in frontend/, as make test does)")
    script = json.loads((FRONTEND / "package.json").read_text())["scripts"]["gen:api"]
    target = "src/generated/api.ts"
    assert script.startswith("openapi-typescript openapi.json ") and script.endswith(f" -o {target}"), script
    out = tmp_path / "api.ts"
    command = ["npx", "--no-install", *script.removesuffix(target).split(), str(out)]
    done = subprocess.run(command, cwd=FRONTEND, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert out.read_text(encoding="utf-8") == GENERATED.read_text(encoding="utf-8"), \
        f"frontend/src/generated/api.ts is not what openapi-typescript makes of frontend/openapi.json: {REGENERATE}"


def test_types_ts_takes_its_wire_types_from_the_generated_ones():
    text = (FRONTEND / "src" / "types.ts").read_text(encoding="utf-8")
    assert 'from "./generated/api"' in text
    assert "interface " not in text, "frontend/src/types.ts writes a wire shape by hand: alias the generated one"


def test_every_route_declares_its_answer_and_its_errors_as_problems(doc):
    app = create_app(Settings(token="openapi-document"))
    routes = [r for r in api_routes(app.router.routes) if r.include_in_schema]
    assert len(routes) > 30
    undeclared = [f"{sorted(r.methods)} {r.path}" for r in routes if r.response_model is None and r.status_code != 204]
    assert not undeclared, f"routes without a response model (backend/api/schemas.py): {undeclared}"
    for path, item in doc["paths"].items():
        for method, operation in item.items():
            for status, response in operation["responses"].items():
                where = f"{method.upper()} {path} {status}"
                if status.startswith(("4", "5")):
                    assert list(response["content"]) == [PROBLEM_MEDIA_TYPE], where
                elif status != "204":
                    schema = response["content"]["application/json"]["schema"]
                    assert schema.get("$ref") or schema.get("type") == "array" and schema["items"].get("$ref"), \
                        f"{where}: an answer without a model ({schema})"
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "TelemetryFrame" in schemas
    with_token = [op for item in doc["paths"].values() for op in item.values() if op.get("security")]
    assert with_token and all({"401", "403"} <= set(op["responses"]) for op in with_token)


@pytest.mark.parametrize("built", [False, True], ids=["without the dashboard", "with the dashboard"])
def test_a_405_says_which_methods_are_allowed(tmp_path, built):
    dist = tmp_path / "dist"
    if built:
        dist.mkdir()
        (dist / "index.html").write_text("<!doctype html><title>x</title>")
    app = create_app(Settings(token="openapi-document", allowed_hosts=("testserver",)), frontend_dist=dist)
    client = TestClient(app)  # no lifespan: routing and the problem handlers only
    r = client.put("/api/links")
    assert r.status_code == 405 and r.headers["allow"] == "DELETE, GET, POST", (r.status_code, r.headers)
    assert r.headers["content-type"] == PROBLEM_MEDIA_TYPE and r.json()["status"] == 405
    r = client.delete("/api/flights/3/compare")
    assert r.status_code == 405 and r.headers["allow"] == "GET"
    if built:
        r = client.post("/index.html")
        assert r.status_code == 405 and r.headers["allow"] == "GET, HEAD"


def test_wrong_methods_and_bad_ids_with_the_dashboard_built(tmp_path):
    """With the dashboard's files mounted at "/", a method an API path does not answer is still a 405 with its
    Allow, and an id that converts to no route (/api/flights/abc) a 404 - not the mount's 404 / 405."""
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<!doctype html><title>dashboard</title>")
    app = create_app(Settings(data_dir=tmp_path / "data", token="test-token-1"), frontend_dist=dist)
    with TestClient(app, base_url="http://127.0.0.1") as c:
        wrong = c.get("/api/calibration/mag/apply")
        assert wrong.status_code == 405 and wrong.headers["allow"] == "POST", wrong.text
        assert c.put("/api/params/batch").headers["allow"] == "POST"
        for method, path in (("DELETE", "/api/flights/abc"), ("PATCH", "/api/flights/null,null"),
                             ("POST", "/api/flights/abc/runs"), ("GET", "/api/nothing")):
            answer = c.request(method, path)
            assert answer.status_code == 404 and "no resource" in answer.json()["detail"], (method, path, answer.text)
        assert c.delete("/index.html").headers["allow"] == "GET, HEAD"
        assert c.get("/").status_code == 200
