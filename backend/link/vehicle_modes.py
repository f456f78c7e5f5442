"""The flight modes a vehicle announces itself (AVAILABLE_MODES, CURRENT_MODE), per system id: when to ask
for them and the table once whole.

    modes = VehicleModes()
    for sysid, index in modes.due(now): send MAV_CMD_REQUEST_MESSAGE(435, index); modes.asked(sysid, now)
    modes.on_mode(record); modes.on_current(record); modes.table(sysid) -> [AvailableMode] or None

A vehicle is asked after its first HEARTBEAT (once booted) for every mode (param2 0), again every
``retry_interval`` s while nothing came; once some came, each missing ``mode_index`` is asked for by itself
(a lossy link loses some of the list). ``max_asks`` rounds at most; a refusing ACK (UNSUPPORTED, FAILED,
DENIED) stops the asking: the vehicle has no list, and the station names its modes from the ArduPilot / PX4
tables.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

from backend.link.decode import AvailableMode, CurrentMode


@dataclass(slots=True)
class _Asking:
    entries: dict[int, AvailableMode] = field(default_factory=dict)  # mode_index -> entry
    number_modes: int | None = None
    next_ask: float = -math.inf  # monotonic s
    asks: int = 0
    refused: bool = False
    current: CurrentMode | None = None

    @property
    def whole(self) -> bool:
        return self.number_modes is not None and len(self.entries) == self.number_modes


class VehicleModes:
    """The vehicles' own mode lists (module docstring). Thread-safe."""

    def __init__(self, retry_interval: float = 1.0, max_asks: int = 10) -> None:
        if not (retry_interval > 0.0 and max_asks >= 1):
            raise ValueError(f"need retry_interval > 0 s and max_asks >= 1, got {retry_interval}, {max_asks}")
        self.retry_interval = retry_interval
        self.max_asks = max_asks
        self._lock = threading.Lock()
        self._vehicles: dict[int, _Asking] = {}

    def heard(self, sysid: int) -> None:
        """A HEARTBEAT of ``sysid``: the first one starts the asking."""
        with self._lock:
            self._vehicles.setdefault(sysid, _Asking())

    def due(self, now: float) -> list[tuple[int, int]]:
        """(sysid, param2) of the requests to send now: 0 for the whole list, else a missing mode_index."""
        out = []
        with self._lock:
            for sysid, a in self._vehicles.items():
                if a.whole or a.refused or a.asks >= self.max_asks or now < a.next_ask:
                    continue
                if a.number_modes is None:
                    out.append((sysid, 0))
                else:
                    out += [(sysid, k) for k in range(1, a.number_modes + 1) if k not in a.entries]
        return out

    def asked(self, sysid: int, now: float) -> None:
        """The requests of ``sysid`` due now were sent."""
        with self._lock:
            a = self._vehicles.setdefault(sysid, _Asking())
            a.asks += 1
            a.next_ask = now + self.retry_interval

    def refused(self, sysid: int) -> None:
        """The vehicle refused REQUEST_MESSAGE(AVAILABLE_MODES): it has no list to give."""
        with self._lock:
            self._vehicles.setdefault(sysid, _Asking()).refused = True

    def on_mode(self, mode: AvailableMode) -> None:
        """An AVAILABLE_MODES entry (a list of another length than the one being collected starts again)."""
        if not 1 <= mode.mode_index <= mode.number_modes:
            return
        with self._lock:
            a = self._vehicles.setdefault(mode.sysid, _Asking())
            if a.number_modes != mode.number_modes:
                a.entries, a.number_modes = {}, mode.number_modes
            a.entries[mode.mode_index] = mode

    def on_current(self, current: CurrentMode) -> None:
        with self._lock:
            self._vehicles.setdefault(current.sysid, _Asking()).current = current

    def table(self, sysid: int) -> list[AvailableMode] | None:
        """The vehicle's whole list in its order, None until every entry came (or when it has none)."""
        with self._lock:
            a = self._vehicles.get(sysid)
            return None if a is None or not a.whole else [a.entries[k] for k in sorted(a.entries)]

    def current(self, sysid: int) -> CurrentMode | None:
        """The vehicle's latest CURRENT_MODE (None: it sends none)."""
        with self._lock:
            a = self._vehicles.get(sysid)
            return None if a is None else a.current
