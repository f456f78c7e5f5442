"""``python -m bench splice``: the simulator flying modes in the demo's flight (circuit, 1800 s) at real
time - for each mode change the lead (sim s from the command to the new flight taking over), the generation
(wall s, in the worker thread) and how long the stream waited for it (wall s; 0: generated ahead)."""

from __future__ import annotations

import time

from backend.link.spec import bound_port, mavlink, open_link
from backend.server import DEMO_DURATION_S, DEMO_SCENARIO
from backend.sim import simulate
from backend.sim.vehicle import MODE_NUMBERS, SimVehicle, VehicleSettings

MODES = ("LOITER", "RTL", "CRUISE", "AUTOLAND")


def run() -> None:
    gcs = open_link("udpin:127.0.0.1:0", 255, 190)
    flight = simulate(DEMO_SCENARIO, seed=0, duration=DEMO_DURATION_S)
    print(f"{'mode':10} {'lead sim s':>10} {'generation s':>12} {'stream waited s':>15}")
    try:
        with SimVehicle(flight, f"udpout:127.0.0.1:{bound_port(gcs)}", VehicleSettings(speed=1.0)) as vehicle:
            vehicle.step_until(20.0)  # in the air on the circuit's first leg
            vehicle.start()
            for mode in MODES:
                count = len(vehicle.splices)
                gcs.recv_match(blocking=True, timeout=1.0)  # the vehicle's address is known
                gcs.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                          mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODE_NUMBERS[mode], 0, 0, 0, 0, 0)
                asked = vehicle.sim_time
                while len(vehicle.splices) == count:
                    gcs.recv_match(blocking=True, timeout=0.05)
                s = vehicle.splices[-1]
                print(f"{mode:10} {s.t - asked:10.2f} {s.generation:12.2f} {s.stall:15.3f}", flush=True)
                end = time.monotonic() + 1.0
                while time.monotonic() < end:
                    gcs.recv_match(blocking=True, timeout=0.05)
    finally:
        gcs.close()
