"""Running the server: ``serve(settings)`` (``wingbeat serve``) and ``demo(host, port)`` (``wingbeat demo``:
the server plus the simulated flapping-wing vehicle over real MAVLink UDP on 127.0.0.1)."""

from __future__ import annotations

import socket

import uvicorn

from backend.app import create_app
from backend.config import Settings

DEMO_SCENARIO = "circuit"
DEMO_DURATION_S = 1800.0  # sim s of the demo flight


def serve(settings: Settings) -> None:
    """Run the server on ``settings.host:settings.port`` until interrupted (Ctrl-C)."""
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level="info")


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port free on ``host`` right now (the OS's pick)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def demo(host: str = "127.0.0.1", port: int = 8000, speed: float = 1.0, seed: int = 0) -> None:
    """The server with a simulated vehicle (``DEMO_SCENARIO`` at ``speed`` x real time) sending to it
    over UDP; prints the dashboard URL; stops both on Ctrl-C."""
    from backend.sim.simulate import simulate
    from backend.sim.vehicle import SimVehicle, VehicleSettings

    udp_port = free_udp_port()
    settings = Settings(host=host, port=port, link=f"udpin:127.0.0.1:{udp_port}")
    flight = simulate(DEMO_SCENARIO, seed=seed, duration=DEMO_DURATION_S)
    with SimVehicle(flight, f"udpout:127.0.0.1:{udp_port}", VehicleSettings(speed=speed)) as vehicle:
        vehicle.start()
        print(f"Wingbeat demo: dashboard at http://{host}:{port}/ (simulated vehicle on udp {udp_port}; Ctrl-C stops)",
              flush=True)
        try:
            serve(settings)
        finally:
            vehicle.stop()
