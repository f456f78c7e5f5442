"""A web page in the operator's browser must not control the station (issue 10, section 1): each test is
an attack such a page (or a process on the machine) makes, against a server with a live link (a fake one,
so the test sees whether it was cut), through FastAPI's TestClient and, for the WebSocket handshakes as
browsers make them, through a real uvicorn server."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn
import websockets.sync.client
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from backend.api import auth
from backend.api.guard import is_same_origin
from backend.api.problems import refuse
from backend.app import create_app
from backend.config import Settings
from backend.server import dashboard_url
from tests.backend.test_replay import write_tlog
from tests.backend.test_replay_api import flight_messages

TOKEN = "s3cret-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BASE = "http://127.0.0.1:8000"  # the station as the browser's address bar names it
OWN_ORIGIN = BASE
EVIL_ORIGIN = "https://evil.example"
LINK = "udpin:127.0.0.1:0"
LOG = "flight.tlog"


class FakeLink:
    """A live link that is "up" until stopped (whatever replaces it must stop it first)."""

    def __init__(self, url: str, on_record) -> None:
        self.url = url
        self.stopped = False

    def start(self) -> None:
        pass

    def stop(self) -> None:
        self.stopped = True

    @property
    def health(self) -> dict:
        return {"state": "stopped" if self.stopped else "up", "url": self.url}


def station(tmp_path: Path, **settings) -> TestClient:
    """A TestClient of a server with a live (fake) link and a log directory holding a real log."""
    logs = tmp_path / "logs"
    logs.mkdir(exist_ok=True)
    write_tlog(logs / LOG, flight_messages())
    defaults = {"link": LINK, "log_dir": logs, "token": TOKEN, "allowed_hosts": ()}
    return TestClient(create_app(Settings(**{**defaults, **settings}), source_factory=FakeLink), base_url=BASE)


@pytest.fixture
def client(tmp_path) -> Iterator[TestClient]:
    with station(tmp_path) as c:
        yield c


def live_link_untouched(client: TestClient) -> bool:
    sources = client.app.state.sources
    return sources.kind == "link" and not sources.source.stopped


def saved_logs(client: TestClient) -> list[str]:
    return sorted(p.name for p in client.app.state.settings.log_dir.iterdir())


# --------------------------------------------------------------------------- cross-site form posts
@pytest.mark.parametrize("content_type", ["text/plain", "application/x-www-form-urlencoded",
                                          "multipart/form-data; boundary=x", None])
def test_a_cross_site_form_upload_is_refused_and_keeps_the_live_link(client, content_type):
    """What any page can send without asking (a form, a no-cors fetch): a "simple" content type or none. Even
    with the token and from the station's own origin, an upload must be application/octet-stream."""
    headers = {**AUTH, "Origin": OWN_ORIGIN} | ({"Content-Type": content_type} if content_type else {})
    r = client.post("/api/replay/upload", params={"name": "x.tlog"}, content=b"junk", headers=headers)
    assert r.status_code == 415 and "application/octet-stream" in r.json()["detail"]
    assert live_link_untouched(client) and saved_logs(client) == [LOG]


def test_a_post_from_a_foreign_origin_is_refused_even_with_the_token(client):
    for method, path, kwargs in [("POST", "/api/replay/upload?name=x.tlog",
                                  {"content": b"junk", "headers": {"Content-Type": "application/octet-stream"}}),
                                 ("POST", "/api/replay", {"json": {"name": LOG}}),
                                 ("POST", "/api/links", {"json": {"url": LINK}}),
                                 ("DELETE", "/api/links", {}),
                                 ("POST", "/api/commands", {"json": {"kind": "mode", "mode": "RTL"}})]:
        headers = {**kwargs.pop("headers", {}), **AUTH, "Origin": EVIL_ORIGIN}
        r = client.request(method, path, headers=headers, **kwargs)
        assert r.status_code == 403 and EVIL_ORIGIN in r.json()["detail"], (method, path, r.text)
        assert r.headers["content-type"] == "application/problem+json"
    assert live_link_untouched(client) and saved_logs(client) == [LOG]
    assert client.get("/api/links", headers={"Origin": EVIL_ORIGIN}).status_code == 200  # reads are not changes


def test_a_json_body_sent_as_text_plain_is_refused(client):
    """A form can post text/plain whose text is JSON; FastAPI >= 0.132 does not read that as JSON."""
    for content_type in ("text/plain", None):
        headers = {**AUTH} | ({"Content-Type": content_type} if content_type else {})
        r = client.post("/api/replay", content=f'{{"name": "{LOG}"}}', headers=headers)
        assert r.status_code == 422 and r.json()["title"] == "Unprocessable Entity", r.text
    assert live_link_untouched(client)


# --------------------------------------------------------------------------- DNS rebinding
@pytest.mark.parametrize("host", ["evil.example", "evil.example:8000", "127.0.0.1.evil.example", "", "[::2]:8000"])
def test_a_foreign_host_is_refused(client, host):
    """A page of evil.example whose name now resolves to 127.0.0.1 sends its own name as the Host."""
    for method, path in [("GET", "/"), ("GET", "/api/state"), ("GET", "/viser/"), ("POST", "/api/links")]:
        r = client.request(method, path, headers={**AUTH, "Host": host}, json={"url": LINK})
        assert r.status_code == 421 and "does not answer to the host" in r.json()["detail"], (method, path)
    with pytest.raises(WebSocketDenialResponse) as refused, client.websocket_connect("/ws/telemetry",
                                                                                    headers={"Host": host}):
        pass
    assert refused.value.status_code == 421
    assert live_link_untouched(client)


def test_the_hosts_the_station_answers_to(tmp_path):
    with station(tmp_path, host="10.1.2.3", allowed_hosts=("gcs.local",)) as c:
        for host in ("127.0.0.1:8000", "localhost", "LOCALHOST:80", "[::1]:8000", "10.1.2.3:8000", "gcs.local"):
            assert c.get("/api/health", headers={**AUTH, "Host": host}).status_code == 200, host  # (a private view)
        assert c.get("/api/health", headers={**AUTH, "Host": "other.local"}).status_code == 421


def test_allowed_hosts_from_the_environment(monkeypatch):
    monkeypatch.setenv("WINGBEAT_ALLOWED_HOSTS", "gcs.local, 10.0.0.5")
    assert {"gcs.local", "10.0.0.5", "127.0.0.1", "localhost", "::1"} <= Settings().host_names
    assert "0.0.0.0" not in Settings(host="0.0.0.0").host_names  # a wildcard bind names no host


@pytest.mark.parametrize("origin, host, same", [
    ("http://127.0.0.1:8000", "127.0.0.1:8000", True), ("http://LOCALHOST", "localhost:80", True),
    ("http://[::1]:8000", "[::1]:8000", True), ("http://127.0.0.1:9000", "127.0.0.1:8000", False),
    ("http://localhost:8000", "127.0.0.1:8000", False), ("null", "127.0.0.1:8000", False),
    ("file://", "127.0.0.1:8000", False), ("http://evil.example", "evil.example", True),
    ("https://evil.example", "evil.example", False)])
def test_same_origin(origin, host, same):
    """(A foreign page on its own host is "same origin" here; the Host check refuses it first.)"""
    assert is_same_origin(origin, host, "http") is same


# --------------------------------------------------------------------------- the token on loopback
CHANGES = [("POST", "/api/links", {"json": {"url": LINK}}), ("DELETE", "/api/links", {}),
           ("POST", "/api/replay", {"json": {"name": LOG}}), ("PATCH", "/api/replay", {"json": {"paused": True}}),
           ("POST", "/api/replay/upload?name=x.tlog",
            {"content": b"junk", "headers": {"Content-Type": "application/octet-stream"}}),
           ("POST", "/api/commands", {"json": {"kind": "mode", "mode": "RTL"}})]


@pytest.mark.parametrize("method, path, kwargs", CHANGES, ids=[f"{m} {p}" for m, p, _ in CHANGES])
@pytest.mark.parametrize("authorization, status", [(None, 401), ("Bearer not-the-token", 403),
                                                   ("Bearer ", 401), (f"Basic {TOKEN}", 401),
                                                   (f"Bearer {TOKEN}x", 403)])
def test_a_change_without_the_token_is_refused_on_loopback(client, method, path, kwargs, authorization, status):
    """A process of another user on the machine (or a page that got past the Origin check) has no token."""
    headers = {**kwargs.get("headers", {})} | ({"Authorization": authorization} if authorization else {})
    r = client.request(method, path, headers=headers, **{k: v for k, v in kwargs.items() if k != "headers"})
    assert r.status_code == status and r.headers["www-authenticate"] == "Bearer", r.text
    assert live_link_untouched(client) and saved_logs(client) == [LOG]


def test_the_token_is_compared_in_constant_time(client, monkeypatch):
    compared = []

    def spy(a, b):
        compared.append((a, b))
        return a == b

    monkeypatch.setattr(auth.hmac, "compare_digest", spy)
    assert client.delete("/api/links", headers={"Authorization": "Bearer guess-1234"}).status_code == 403
    assert compared == [(b"guess-1234", TOKEN.encode())] and live_link_untouched(client)


def test_the_api_docs_declare_the_token_on_every_change(client):
    """/docs offers "Authorize" for the bearer token, and each change route asks for it."""
    spec = client.get("/openapi.json").json()
    assert spec["components"]["securitySchemes"]["HTTPBearer"]["scheme"] == "bearer"
    for method, path, _ in CHANGES:
        assert spec["paths"][path.partition("?")[0]][method.lower()]["security"] == [{"HTTPBearer": []}], path


def test_viewing_is_open_on_loopback(client):
    assert client.get("/api/state").status_code == 200 and client.get("/viser/").status_code == 200
    with client.websocket_connect(f"{BASE.replace('http', 'ws')}/ws/telemetry",
                                  headers={"Origin": OWN_ORIGIN}) as ws:
        assert ws.receive_json()["type"] == "telemetry"


def test_a_private_view_needs_the_token_or_the_dashboards_cookie(tmp_path):
    with station(tmp_path, private_view=True) as c:
        assert c.get("/").status_code == 200  # the dashboard's files hold no data
        for path in ("/api/state", "/viser/", "/openapi.json", "/docs"):
            assert c.get(path).status_code == 401, path
        assert c.get("/api/state", headers={"Authorization": "Bearer wrong-token"}).status_code == 403
        assert c.get("/api/state", headers=AUTH).status_code == 200
        cookie = {"Cookie": f"wingbeat-token-8000={TOKEN}"}
        assert c.get("/api/state", headers=cookie).status_code == 200
        another_port = {"Cookie": f"wingbeat-token-9000={TOKEN}"}  # another station's on this machine
        assert c.get("/api/state", headers=another_port).status_code == 401
        with pytest.raises(WebSocketDenialResponse) as refused, c.websocket_connect("ws://127.0.0.1:8000/ws/telemetry"):
            pass
        assert refused.value.status_code == 401
        with c.websocket_connect("ws://127.0.0.1:8000/ws/telemetry", headers=cookie) as ws:
            assert ws.receive_json()["type"] == "telemetry"
        assert c.delete("/api/links", headers=cookie).status_code == 401  # the cookie is for viewing only
        assert live_link_untouched(c)


# --------------------------------------------------------------------------- a junk log while live
def test_a_junk_upload_while_live_keeps_the_live_link(client):
    """Today's incident: a junk body cut the live link before it was found not to be a log."""
    for junk in (b"", b"<html>not a log</html>" * 100, b"\x1f\x8b" + bytes(500)):
        r = client.post("/api/replay/upload", params={"name": "junk.tlog"}, content=junk,
                        headers={**AUTH, "Content-Type": "application/octet-stream"})
        assert r.status_code == 422 and "junk.tlog" in r.json()["detail"], r.text
        assert live_link_untouched(client) and client.get("/api/links").json()["link"]["kind"] == "link"
        assert saved_logs(client) == [LOG]  # neither the upload nor its partial file


def test_opening_a_junk_log_of_the_log_directory_keeps_the_live_link(client):
    (client.app.state.settings.log_dir / "broken.bin").write_bytes(b"\xa3\x95" + bytes(2000))
    r = client.post("/api/replay", json={"name": "broken.bin"}, headers=AUTH)
    assert r.status_code == 422 and "broken.bin" in r.json()["detail"]
    assert live_link_untouched(client)
    r = client.post("/api/replay", json={"name": LOG, "paused": True}, headers=AUTH)  # a real log still opens
    assert r.status_code == 201 and client.app.state.sources.kind == "log"


# --------------------------------------------------------------------------- a real server, as browsers connect
class RealServer:
    """create_app under uvicorn on a free 127.0.0.1 port, in a thread."""

    def __init__(self, settings: Settings) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.app = create_app(settings, source_factory=FakeLink)
        self.server = uvicorn.Server(uvicorn.Config(self.app, log_level="warning", lifespan="on"))
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]}, daemon=True)

    def __enter__(self) -> RealServer:
        self.thread.start()
        deadline = time.monotonic() + 60.0
        while not self.server.started:
            assert time.monotonic() < deadline and self.thread.is_alive(), "uvicorn did not start"
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(15.0)
        self.sock.close()


@pytest.fixture(scope="module")
def real_server() -> Iterator[RealServer]:
    with RealServer(Settings(link=LINK, token=TOKEN, allowed_hosts=())) as server:
        yield server


@pytest.mark.parametrize("path", ["/ws/telemetry", "/viser"])
def test_a_cross_origin_websocket_is_refused_by_a_real_server(real_server, path):
    """A page of another site opens a WebSocket to the station (browsers send its Origin; no CORS applies)."""
    url = f"ws://127.0.0.1:{real_server.port}{path}"
    subprotocols = ["viser-v1"] if path == "/viser" else None
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        websockets.sync.client.connect(url, origin=EVIL_ORIGIN, open_timeout=10)
    assert refused.value.response.status_code == 403
    rebinding = socket.create_connection(("127.0.0.1", real_server.port))  # evil.example resolved to 127.0.0.1
    with pytest.raises(websockets.exceptions.InvalidStatus) as rebound:
        websockets.sync.client.connect(f"ws://evil.example:{real_server.port}{path}", sock=rebinding, open_timeout=10)
    assert rebound.value.response.status_code == 421
    own = f"http://127.0.0.1:{real_server.port}"
    if path == "/ws/telemetry":
        with websockets.sync.client.connect(url, origin=own, open_timeout=10) as ws:
            assert '"type":"telemetry"' in ws.recv(timeout=10)
    else:  # viser answers its own subprotocol only; the bridge's handshake is accepted from the own origin
        with websockets.sync.client.connect(url, origin=own, subprotocols=subprotocols, open_timeout=10) as ws:
            assert ws.response.status_code == 101  # (whether viser keeps a silent client open is viser's affair)


def test_a_foreign_host_is_refused_by_a_real_server(real_server):
    base = f"http://127.0.0.1:{real_server.port}"
    assert httpx.get(f"{base}/api/state", headers={"Host": "evil.example"}).status_code == 421
    assert httpx.get(f"{base}/api/state").status_code == 200


def test_the_printed_dashboard_url_carries_the_token():
    assert dashboard_url(Settings(token="abcd-1234/+", port=8123)) == "http://127.0.0.1:8123/?token=abcd-1234%2F%2B"
    assert dashboard_url(Settings(host="0.0.0.0", token=TOKEN)) == f"http://127.0.0.1:8000/?token={TOKEN}"
    assert dashboard_url(Settings(host="::1", token=TOKEN)).startswith("http://[::1]:8000/?token=")


def test_a_handshake_is_closed_where_the_server_cannot_answer_it_with_a_problem():
    """An ASGI server without the WebSocket denial response extension: the refusal is a close (1008)."""
    sent: list[dict] = []

    async def send(message: dict) -> None:
        sent.append(message)

    async def receive() -> dict:
        return {"type": "websocket.connect"}

    asyncio.run(refuse({"type": "websocket", "extensions": {}}, receive, send, 403, "cross-origin"))
    assert sent == [{"type": "websocket.close", "code": 1008, "reason": "cross-origin"}]
