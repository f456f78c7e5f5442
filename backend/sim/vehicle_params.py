"""The simulated autopilot's parameters, answered as ArduPilot answers the MAVLink parameter protocol.

    table = VehicleParams(system_id=1)
    table.request_list()                       # PARAM_REQUEST_LIST: every index queued
    for msg in table.due(burst=20): send(msg)  # the list streams, ``burst`` PARAM_VALUEs per call
    table.read(index=3) / table.read(name="COMPASS_OFS_X")   # PARAM_REQUEST_READ: one PARAM_VALUE (None: unknown)
    value, text = table.set("COMPASS_OFS_X", 12.3)           # PARAM_SET: the answer and a STATUSTEXT or None
    table.corrected_field(raw_gauss), table.corrected_accel(raw)  # what the sensors report under the parameters

The table (:data:`DEFAULTS`): the calibration parameters a ground station uploads (COMPASS_OFS_* mG,
COMPASS_DIA_* / COMPASS_ODI_* the soft-iron matrix, INS_ACCOFFS_* m/s^2, INS_ACCSCAL_*, INS_GYROFFS_* rad/s) and
a few others with ArduPilot's types: SYSID_THISMAV (INT8, the vehicle's system id), ARMING_CHECK (INT32
bitmask), COMPASS_USE (INT8), LOG_BITMASK (INT32), SYSID_SW_TYPE (INT8, read-only). As ArduPilot
(GCS_Param.cpp, AP_Param::set_float): values are stored as their type (floats as float32, integers from a
float + 0.01 truncated and clamped: :func:`backend.link.params.stored_value`); a set is echoed as a
PARAM_VALUE with index 65535 (-1); a read-only parameter answers "Param write denied (NAME)" and its old
value; an unknown name or a non-finite value is ignored (no answer). The compass and accelerometer parameters
correct what the vehicle reports, as ArduPilot's do (the conversion: :mod:`backend.calibration.ardupilot_params`):
``corrected_field`` and ``corrected_accel`` apply our model ``matrix @ (raw - offset)`` of the parameters in force
(identity by default). The gyro offsets are bookkeeping.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

import numpy as np

from backend.calibration.ardupilot_params import accel_model, accel_names, compass_model, compass_names
from backend.link.params import NO_INDEX, stored_value
from backend.link.spec import mavlink

_F, _I8, _I32 = mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_INT32

DEFAULTS: Mapping[str, tuple[float, int]] = MappingProxyType({
    **{f"COMPASS_OFS_{a}": (0.0, _F) for a in "XYZ"},
    **{f"COMPASS_DIA_{a}": (1.0, _F) for a in "XYZ"},
    **{f"COMPASS_ODI_{a}": (0.0, _F) for a in "XYZ"},
    **{f"INS_ACCOFFS_{a}": (0.0, _F) for a in "XYZ"},
    **{f"INS_ACCSCAL_{a}": (1.0, _F) for a in "XYZ"},
    **{f"INS_GYROFFS_{a}": (0.0, _F) for a in "XYZ"},
    "ARMING_CHECK": (1.0, _I32), "COMPASS_USE": (1.0, _I8), "LOG_BITMASK": (65535.0, _I32),
    "SYSID_SW_TYPE": (0.0, _I8), "SYSID_THISMAV": (1.0, _I8)})
"""name -> (default value, MAV_PARAM_TYPE); SYSID_THISMAV takes the vehicle's system id."""

READ_ONLY = frozenset({"SYSID_SW_TYPE"})
SENSOR_PARAMS = frozenset(compass_names() + accel_names())  # the parameters that change what the sensors report


class VehicleParams:
    """The parameter table of one simulated vehicle and its list stream (module docstring)."""

    def __init__(self, system_id: int) -> None:
        self.values: dict[str, float] = {name: stored_value(v, t) for name, (v, t) in DEFAULTS.items()}
        self.values["SYSID_THISMAV"] = float(system_id)
        self.types: dict[str, int] = {name: t for name, (_, t) in DEFAULTS.items()}
        self.names: list[str] = sorted(self.values)  # index -> name
        self._queue: deque[int] = deque()
        self._compass = self._accel = (np.zeros(3), np.eye(3))  # (offset, matrix) of our model, in force
        self._refresh_corrections()

    def request_list(self) -> None:
        """PARAM_REQUEST_LIST: stream every parameter from index 0 (a running stream starts again)."""
        self._queue = deque(range(len(self.names)))

    def due(self, burst: int) -> list[Any]:
        """The next ``burst`` PARAM_VALUE messages of the list stream (empty when it is done)."""
        out = []
        while self._queue and len(out) < burst:
            i = self._queue.popleft()
            out.append(self._value(self.names[i], i))
        return out

    def read(self, index: int = -1, name: str = "") -> Any | None:
        """PARAM_REQUEST_READ: by ``index`` (>= 0), else by ``name``; None for an unknown one."""
        if 0 <= index < len(self.names):
            return self._value(self.names[index], index)
        if index < 0 and name in self.values:
            return self._value(name, self.names.index(name))
        return None

    def set(self, name: str, value: float) -> tuple[Any | None, str | None]:
        """PARAM_SET: (the PARAM_VALUE answer or None, the STATUSTEXT to send or None)."""
        if name not in self.values or not math.isfinite(value):
            return None, None
        if name in READ_ONLY:
            return self._value(name, NO_INDEX), f"Param write denied ({name})"
        self.values[name] = stored_value(value, self.types[name])
        if name in SENSOR_PARAMS:
            self._refresh_corrections()
        return self._value(name, NO_INDEX), None

    def corrected_field(self, raw_gauss: np.ndarray) -> np.ndarray:
        """The field (G, body) the vehicle reports for the ``raw`` one under its COMPASS_* parameters."""
        offset_mgauss, matrix = self._compass
        return matrix @ (np.asarray(raw_gauss, dtype=float) - offset_mgauss / 1000.0)

    def corrected_accel(self, raw: np.ndarray) -> np.ndarray:
        """The specific force (m/s^2, body) the vehicle reports for ``raw`` under its INS_ACC* parameters."""
        offset, matrix = self._accel
        return matrix @ (np.asarray(raw, dtype=float) - offset)

    def _refresh_corrections(self) -> None:
        self._compass, self._accel = compass_model(self.values), accel_model(self.values)

    def _value(self, name: str, index: int) -> Any:
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), self.values[name], self.types[name],
                                                   len(self.names), index)


__all__ = ["DEFAULTS", "READ_ONLY", "VehicleParams"]
