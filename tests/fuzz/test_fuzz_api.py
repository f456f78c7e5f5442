"""Property-based tests of the REST API: random names, paths, query values and JSON bodies on every route.

The server is :func:`create_app` with a (fake) live link and a log directory, as in test_web_security.py;
every request carries the token, so what is exercised is validation and the routes' own refusals. The
routes and their parameters are read from the app's OpenAPI schema (every route of ``app.routes`` that
serves JSON), and random paths under ``/api`` are tried too. Property: every answer is below 500 - a
rejection is a 4xx problem body ``{status, title, detail}`` - and the server still answers afterwards.
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from backend.app import create_app
from backend.config import Settings
from tests.backend.test_replay import write_tlog
from tests.backend.test_replay_api import flight_messages
from tests.backend.test_web_security import AUTH, BASE, LINK, LOG, TOKEN, FakeLink
from tests.fuzz.campaign import campaign

pytestmark = pytest.mark.fuzz

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2 ** 70, 2 ** 70) | st.floats(allow_nan=False) | st.text(max_size=40),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=12), children, max_size=4),
    max_leaves=12)
names = st.one_of(st.text(max_size=40), st.sampled_from([LOG, "../" + LOG, "..", "a.tlog.gz", "%00", "x" * 300]),
                  st.integers(-2 ** 40, 2 ** 40).map(str))
query_values = st.one_of(names, st.floats().map(str), st.sampled_from(["", "nan", "inf", "-1", "0", "1e309"]))


@pytest.fixture(scope="module")
def client() -> Iterator[TestClient]:
    with tempfile.TemporaryDirectory(prefix="wingbeat-fuzz-api-") as directory:
        logs = Path(directory) / "logs"
        logs.mkdir()
        write_tlog(logs / LOG, flight_messages())
        settings = Settings(link=LINK, log_dir=logs, temp_dir=Path(directory), token=TOKEN, allowed_hosts=())
        with TestClient(create_app(settings, source_factory=FakeLink), base_url=BASE) as c:
            yield c


def operations(client: TestClient) -> list[tuple[str, str, dict[str, Any]]]:
    """(method, path template, OpenAPI operation) of every JSON route."""
    return [(method.upper(), path, op) for path, item in client.app.openapi()["paths"].items()
            for method, op in item.items()]


@st.composite
def requests(draw: st.DrawFn, ops: list[tuple[str, str, dict[str, Any]]]) -> tuple[str, str, dict[str, Any]]:
    """A request to one of ``ops``: path parameters and query values random, some left out; a random body."""
    method, template, op = draw(st.sampled_from(ops))
    path = re.sub(r"\{[^}]+\}", lambda _: quote(draw(names), safe="") or "x", template)  # as a client sends it
    query = {p["name"]: draw(query_values) for p in op.get("parameters", [])
             if p["in"] == "query" and draw(st.booleans())}
    query.update(draw(st.dictionaries(st.text(max_size=8), query_values, max_size=2)))
    kwargs: dict[str, Any] = {"params": query, "headers": dict(AUTH)}
    if method in ("POST", "PUT", "PATCH"):
        if "application/octet-stream" in op.get("requestBody", {}).get("content", {}):
            kwargs["content"] = draw(st.binary(max_size=512))
            kwargs["headers"]["Content-Type"] = "application/octet-stream"
        else:
            kwargs["json"] = draw(json_values)
    return method, path, kwargs


def answered_without_a_server_error(client: TestClient, method: str, path: str, kwargs: dict[str, Any]) -> None:
    r = client.request(method, path, **kwargs)
    assert r.status_code < 500, f"{method} {path} {kwargs} -> {r.status_code} {r.text[:400]}"
    if r.status_code >= 400 and r.headers.get("content-type", "").startswith("application/"):
        problem = r.json()
        assert {"status", "title", "detail"} <= set(problem) and problem["status"] == r.status_code


@campaign(150)
@given(data=st.data())
def test_random_requests_on_every_route_get_no_server_error(client: TestClient, data: st.DataObject) -> None:
    method, path, kwargs = data.draw(requests(operations(client)))
    answered_without_a_server_error(client, method, path, kwargs)


@campaign(40)
@given(method=st.sampled_from(["GET", "POST", "PUT", "PATCH", "DELETE"]),
       path=st.lists(names.map(lambda name: quote(name, safe="")), min_size=1, max_size=4).map(
           lambda parts: "/api/" + "/".join(parts)),
       body=json_values)
def test_random_paths_get_no_server_error(client: TestClient, method: str, path: str, body: Any) -> None:
    kwargs: dict[str, Any] = {"headers": dict(AUTH)} | ({"json": body} if method != "GET" else {})
    answered_without_a_server_error(client, method, path, kwargs)
    assert client.get("/api/health").status_code == 200  # and the server goes on
