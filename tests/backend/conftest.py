"""Backend-test configuration: FastAPI's TestClient names the server "testserver" (its ``ws://`` URLs too),
so the suite configures that name as one every server it makes answers to, as an operator configures a LAN
name with WINGBEAT_ALLOWED_HOSTS. The tests of the Host check (test_web_security.py) send other names."""

from __future__ import annotations

import os

os.environ.setdefault("WINGBEAT_ALLOWED_HOSTS", "testserver")
