"""Running the server: ``serve(settings)`` (``wingbeat serve``) and ``demo(host, port)`` (``wingbeat demo``:
the server plus the simulated flapping-wing vehicle over real MAVLink UDP on 127.0.0.1). Both print the
dashboard's URL with the API token (:func:`dashboard_url`): the dashboard keeps the token and takes it out
of the address bar."""

from __future__ import annotations

import socket
import threading
import time
import urllib.request
from typing import TYPE_CHECKING
from urllib.parse import quote

import uvicorn

from backend.app import create_app, link_settings
from backend.config import WILDCARD_HOSTS, Settings
from backend.warmup import warm_up

if TYPE_CHECKING:
    from backend.sim.vehicle import SimVehicle

DEMO_SCENARIO = "circuit"
DEMO_DURATION_S = 1800.0  # sim s of the demo flight


def serve(settings: Settings, sim_vehicle: SimVehicle | None = None) -> None:
    """Run the server on ``settings.host:settings.port`` until interrupted (Ctrl-C); ``sim_vehicle``: the
    simulated vehicle it hosts (``/api/sim``)."""
    uvicorn.run(create_app(settings, sim_vehicle=sim_vehicle), host=settings.host, port=settings.port,
                log_level="info")


def local_base_url(settings: Settings) -> str:
    """``http://HOST:PORT`` of the server as this machine reaches it (127.0.0.1 for a wildcard bind)."""
    host = "127.0.0.1" if settings.host in WILDCARD_HOSTS else settings.host
    return f"http://{f'[{host}]' if ':' in host else host}:{settings.port}"


def dashboard_url(settings: Settings) -> str:
    """The dashboard's URL carrying the API token (``/?token=...``), to print at start."""
    return f"{local_base_url(settings)}/?token={quote(settings.token, safe='')}"


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` right now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


SERVER_START_TIMEOUT_S = 120.0  # the demo vehicle waits this long for the server to listen


def _start_when_serving(vehicle: SimVehicle, settings: Settings, timeout: float = SERVER_START_TIMEOUT_S) -> None:
    """Start ``vehicle`` as soon as the server's /api/health answers (the server's link is open by then)."""
    health = urllib.request.Request(f"{local_base_url(settings)}/api/health",
                                    headers={"Authorization": f"Bearer {settings.token}"})  # a private view too
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(health, timeout=1.0):
                break
        except OSError:
            time.sleep(0.1)
    vehicle.start()


def demo(host: str = "127.0.0.1", port: int = 8000, speed: float = 1.0, seed: int = 0) -> None:
    """The server with a simulated vehicle (``DEMO_SCENARIO`` at ``speed`` x real time) sending to it
    over UDP (signed, with the server's signing key, when one is set); prints the dashboard URL; stops both
    on Ctrl-C."""
    from backend.sim.simulate import simulate
    from backend.sim.vehicle import SimVehicle, VehicleSettings

    udp_port = free_udp_port()
    settings = Settings(host=host, port=port, link=f"udpin:127.0.0.1:{udp_port}")
    flight = simulate(DEMO_SCENARIO, seed=seed, duration=DEMO_DURATION_S)
    print("Wingbeat demo: preparing the estimators (compiled on the first run only) ...", flush=True)
    warm_up()
    key = link_settings(settings).signing_key  # WINGBEAT_SIGNING_KEY signs both ends
    with SimVehicle(flight, f"udpout:127.0.0.1:{udp_port}", VehicleSettings(speed=speed, signing_key=key)) as vehicle:
        # the vehicle takes off once the server listens, so that its still seconds on the ground (where the
        # gyro bias is learned) reach the estimators, as a real vehicle's would before a flight
        threading.Thread(target=_start_when_serving, args=(vehicle, settings), name="demo-vehicle",
                         daemon=True).start()
        print(f"Wingbeat demo: dashboard at {dashboard_url(settings)} (simulated vehicle on udp {udp_port}; "
              "Ctrl-C stops)", flush=True)
        try:
            serve(settings, vehicle)
        finally:
            vehicle.stop()
