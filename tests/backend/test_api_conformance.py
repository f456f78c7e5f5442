"""The API against its own document: schemathesis with every check (server errors, status codes, media types,
response schemas, headers, schema-valid requests accepted and schema-violating ones refused, undeclared
methods, authentication, use after free, stateful links) over ~1,500 generated requests (the coverage phase's
boundary and mutation cases, then a few per operation fuzzed, then stateful chains) to a running demo
(``wingbeat demo``: commands, parameter sets and uploads reach its simulated vehicle only), with the API
token as ``Authorization: Bearer``. No failure may be found. A frame of its WebSocket, which no route answers,
is checked against the document's ``TelemetryFrame`` first.

``POST /api/links`` is left out: a generated link URL names any host, and the station would send MAVLink to
it (the document's pattern of link URLs is checked against the parser in test_link_spec_pattern below)."""

from __future__ import annotations

import asyncio
import json
import os
import re
import subprocess
import sys
import time
import urllib.request
from importlib.util import find_spec
from pathlib import Path

import pytest
import websockets
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.api.schemas import TelemetryFrame
from backend.link.spec import LINK_URL_PATTERN, LinkSpecError, mavlink, parse_link
from tests import servers
from tests.backend.test_replay import write_tlog
from tests.servers import ARTIFACTS, DemoServer, free_tcp_port

TOKEN = "conformance-token-8c1f"
EXAMPLES = 5  # per operation in the fuzzing phase; the coverage phase adds its boundary cases (~1,500 in all)
SEED = 20261217
RUN_TIMEOUT_S = 300  # the whole schemathesis run (about a minute on a quiet machine)
HOOKS = Path(__file__).with_name("schemathesis_hooks.py")
NOT_FUZZED = ("connect_api_links_post",)  # operation ids (module docstring)


def small_log(path: Path) -> Path:
    """Two seconds of a flapping-wing ArduPlane (HEARTBEAT 1 Hz, RAW_IMU 50 Hz, ATTITUDE 10 Hz) as a .tlog."""
    msgs = []
    for i in range(100):
        ms = 1000 + i * 20
        if i % 50 == 0:
            msgs.append(mavlink.MAVLink_heartbeat_message(16, 3, 0x81, 5, 4, 3))
        msgs.append(mavlink.MAVLink_raw_imu_message(ms * 1000, 0, 0, -1000, 0, 0, 0, 200, 0, -500))
        if i % 5 == 0:
            msgs.append(mavlink.MAVLink_attitude_message(ms, 0.1, -0.05, 0.0, 0, 0, 0))
    write_tlog(path, msgs)
    return path


async def first_frame_with_a_vehicle(url: str, timeout: float = 60.0) -> dict:
    """The first /ws/telemetry frame of the demo that holds its vehicle (and so its link's whole health)."""
    async with websockets.connect(f"ws{url.removeprefix('http')}/ws/telemetry", open_timeout=30) as ws:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            frame = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if frame["vehicle"] is not None and frame["link"] is not None:
                return frame
    raise AssertionError(f"no frame with a vehicle within {timeout} s")


@pytest.mark.skipif(find_spec("schemathesis") is None, reason="schemathesis is not installed (the dev extra)")
def test_the_running_demo_conforms_to_its_api_document(tmp_path, monkeypatch):
    cli = Path(sys.executable).with_name("schemathesis")
    assert cli.exists(), f"no schemathesis command beside {sys.executable}"
    monkeypatch.setattr(servers, "SERVER_START_TIMEOUT_S", 600.0)  # the first demo of a run compiles the estimators
    server = DemoServer(free_tcp_port())
    server.env = {"WINGBEAT_TOKEN": TOKEN, "WINGBEAT_DATA_DIR": str(tmp_path / "data"),
                  "WINGBEAT_LOG_DIR": str(tmp_path / "logs")}
    report = tmp_path / "events.ndjson"
    command = [str(cli), "run", f"{server.url}/openapi.json", "--checks", "all",
               "--header", f"Authorization: Bearer {TOKEN}", "--max-examples", str(EXAMPLES), "--seed", str(SEED),
               "--workers", "1", "--request-timeout", "60", "--no-shrink", "--suppress-health-check", "all",
               "--report", "ndjson", "--report-ndjson-path", str(report),
               *(arg for op in NOT_FUZZED for arg in ("--exclude-operation-id", op))]
    env = {**os.environ, "SCHEMATHESIS_HOOKS": str(HOOKS), "NO_COLOR": "1",
           "WINGBEAT_CONFORMANCE_LOG": str(small_log(tmp_path / "small.tlog"))}
    server.start()
    started = time.monotonic()
    try:
        with urllib.request.urlopen(f"{server.url}/openapi.json", timeout=120) as answer:  # made once, then kept
            assert answer.status == 200  # (schemathesis gives its first load 10 s; a loaded machine needs more)
        frame = asyncio.run(first_frame_with_a_vehicle(server.url))
        TelemetryFrame.model_validate(frame)  # the WebSocket's frames are the document's TelemetryFrame too
        done = subprocess.run(command, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, env=env,
                              cwd=tmp_path)
    finally:
        server.stop()
    seconds = time.monotonic() - started
    output = done.stdout + done.stderr
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "schemathesis.txt").write_text(output)
    requests = sum(line.count('"request"') for line in report.read_text().splitlines()) if report.exists() else 0
    summary = re.findall(r"^Test cases:\s*\n\s*(.+)$", output, re.M)
    print(f"schemathesis: {summary[-1] if summary else '?'}; {requests} requests in {seconds:.0f} s")
    failures = "\n".join(line[:300] for line in output.partition("= FAILURES =")[2].splitlines()
                         if line.strip() and "st replay" not in line)
    assert done.returncode == 0, f"(the whole output: artifacts/schemathesis.txt)\n{failures[:30000]}"
    assert "failures" not in (summary[-1] if summary else "failures"), failures[:30000]
    assert requests >= 300, f"only {requests} requests were sent:\n{output[-5000:]}"


@settings(max_examples=3000, deadline=None)
@given(st.text(st.sampled_from(list("udpintcpoutUDP:,./dev0123456789aCOM -x")), max_size=32))
def test_link_spec_pattern(url):
    """The document's pattern of link URLs (``POST /api/links``) accepts exactly what the parser accepts."""
    try:
        parse_link(url)
        parsed = True
    except LinkSpecError:
        parsed = False
    assert parsed == bool(re.fullmatch(LINK_URL_PATTERN, url)), url

