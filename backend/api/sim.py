"""The simulated vehicle the server hosts (``wingbeat demo``): what it is doing, and turning it through a
calibration motion by itself, so the calibration flows run without hardware.

    GET  /api/sim                          what it can do and is doing (404 when the server hosts none)
    POST /api/sim/turn {"motion": "mag"}   (token) turn through the magnetometer tumble ("mag") or the six
                                           accelerometer faces ("accel"; in step with the vehicle's own
                                           6-position dialogue when one runs): 202 with the state; 409 when
                                           armed, flying, moving or already turning; 404 without a simulator

The vehicle is the one :func:`backend.server.demo` passes to :func:`backend.app.create_app` (``app.state.sim``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from backend.api.deps import TokenDep
from backend.api.problems import PROBLEM_RESPONSES, Problem
from backend.api.schemas import SimMotion, SimState

if TYPE_CHECKING:
    from backend.sim.vehicle import SimVehicle

router = APIRouter(prefix="/api/sim", responses=PROBLEM_RESPONSES)

MOTIONS: tuple[SimMotion, ...] = ("mag", "accel")


class TurnRequest(BaseModel):
    """Turn the vehicle through a calibration motion."""

    model_config = ConfigDict(extra="forbid", strict=True)
    motion: SimMotion = Field(description="mag: the magnetometer tumble; accel: the six accelerometer faces")


def get_sim(request: Request) -> SimVehicle:
    """The hosted simulated vehicle; 404 when the server has none."""
    vehicle = getattr(request.app.state, "sim", None)
    if vehicle is None:
        raise HTTPException(404, "this server hosts no simulated vehicle (wingbeat demo does)")
    return vehicle


SimDep = Annotated[Any, Depends(get_sim)]  # a SimVehicle (its module loads only when one is hosted)


def _state(vehicle: SimVehicle) -> dict[str, Any]:
    turning = vehicle.turning
    north, east, down, heading = vehicle.truth_pose
    return {"position_ned": [north, east, down], "heading_deg": heading, "scenario": vehicle.flight.scenario,
            "sim_time": vehicle.sim_time, "mode": vehicle.mode,
            "armed": vehicle.armed, "flying": vehicle.flying, "at_rest": vehicle.at_rest,
            "activity": vehicle.activity, "turning": turning, "motions": list(MOTIONS),
            "can_turn": not (vehicle.armed or vehicle.flying) and turning is None,
            "splices": [{"label": s.label, "t": s.t, "generation_s": s.generation, "stall_s": s.stall}
                        for s in vehicle.splices[-20:]]}


@router.get("", response_model=SimState, responses={404: {"model": Problem, "description": "no simulator"}})
def state(vehicle: SimDep) -> dict[str, Any]:
    """What the simulated vehicle can do and is doing."""
    return _state(vehicle)


@router.post("/turn", status_code=202, response_model=SimState,
             responses={404: {"model": Problem, "description": "no simulator"},
                        409: {"model": Problem, "description": "armed, flying, moving or already turning"}})
def turn(body: TurnRequest, vehicle: SimDep, _: TokenDep) -> dict[str, Any]:
    """Turn the vehicle through ``motion`` by itself, as an operator would turn it in hand (its state follows
    in GET /api/sim: ``turning`` until the motion ends)."""
    from backend.sim.vehicle import TurnRefused  # loaded only with a simulator (its imports are heavy)

    try:
        vehicle.turn(body.motion)
    except TurnRefused as exc:
        raise HTTPException(409, str(exc)) from exc
    return _state(vehicle)
