"""Wingbeat servers in subprocesses for tests: ``wingbeat demo`` and ``wingbeat serve --link`` on free ports
(output appended to ``artifacts/``), started and waited for, stopped (or killed) at the end."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO_ROOT / "artifacts"
SERVER_START_TIMEOUT_S = 90.0  # the demo simulates its flight before it listens


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


class DemoServer:
    """``wingbeat demo`` on ``port`` in a subprocess; output goes to ``artifacts/demo-server.log``.
    ``dashboard_url`` is the URL with the API token that the server printed, as an operator opens it."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        self.dashboard_url = ""  # read from the server's output by start()
        self.proc: subprocess.Popen[bytes] | None = None
        ARTIFACTS.mkdir(exist_ok=True)
        self.log_path = ARTIFACTS / "demo-server.log"
        self.env: dict[str, str] = {}  # extra environment of the server process (WINGBEAT_* settings)

    def command(self) -> list[str]:
        """The ``wingbeat`` subcommand and its arguments (before --host and --port)."""
        return ["demo"]

    def start(self) -> None:
        log = self.log_path.open("ab")
        printed_from = log.tell()  # this run's output (the log file is shared by runs)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "backend.cli", *self.command(), "--host", "127.0.0.1", "--port", str(self.port)],
            cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **self.env})
        log.close()
        deadline = time.monotonic() + SERVER_START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"the demo server exited with {self.proc.returncode}; see {self.log_path}")
            try:
                with urllib.request.urlopen(f"{self.url}/api/health", timeout=2):
                    pass
            except urllib.error.HTTPError:
                pass  # it answers (a private view asks for the token)
            except (urllib.error.URLError, ConnectionError, TimeoutError):
                time.sleep(0.3)
                continue
            self.dashboard_url = self._printed_url(printed_from)
            return
        self.stop()
        raise RuntimeError(f"the demo server did not answer within {SERVER_START_TIMEOUT_S} s; see {self.log_path}")

    def _printed_url(self, printed_from: int) -> str:
        """The dashboard URL with the token the server printed before it listened (a new token each start)."""
        with self.log_path.open("rb") as log:
            log.seek(printed_from)
            output = log.read().decode(errors="replace")
        found = re.findall(rf"{re.escape(self.url)}/\?token=\S+", output)
        if not found:
            self.stop()
            raise RuntimeError(f"the server printed no dashboard URL with a token; see {self.log_path}")
        return found[-1]

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.terminate()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)
        self.proc = None

    def kill(self) -> None:
        """SIGKILL the server (a crash: nothing runs at its exit) and reap it."""
        if self.proc is None:
            return
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=15)
        self.proc = None

    def status(self, path: str) -> int:
        """The HTTP status of GET ``path``."""
        try:
            with urllib.request.urlopen(f"{self.url}{path}", timeout=5) as resp:
                return resp.status
        except urllib.error.HTTPError as exc:
            return exc.code


class ServeServer(DemoServer):
    """``wingbeat serve --link LINK`` (default ``udpin:127.0.0.1:PORT``, a free port no vehicle talks to) with
    ``log_dir`` as its log directory (WINGBEAT_LOG_DIR) and the extra settings ``env``; output to
    ``artifacts/serve-server.log``."""

    def __init__(self, port: int, log_dir: Path, env: dict[str, str] | None = None, link: str | None = None) -> None:
        super().__init__(port)
        self.log_path = ARTIFACTS / "serve-server.log"
        self.link = link or f"udpin:127.0.0.1:{free_udp_port()}"
        self.env = {"WINGBEAT_LOG_DIR": str(log_dir), **(env or {})}

    def command(self) -> list[str]:
        return ["serve", "--link", self.link]


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]
