"""ArduPilot's accelerometer 6-position calibration as the simulated vehicle runs it (MAV_CMD_PREFLIGHT_CALIBRATION
param5 = 1), following the protocol recorded from ArduPlane SITL (``tests/data/arduplane_accelcal_6pos.json``):

1. The vehicle asks for a pose: COMMAND_LONG MAV_CMD_ACCELCAL_VEHICLE_POS param1 = the position (1 LEVEL, 2 LEFT,
   3 RIGHT, 4 NOSEDOWN, 5 NOSEUP, 6 BACK) to every GCS (target 0/0), with the STATUSTEXT "Place vehicle level
   and press any key." (CRITICAL, as ArduPilot), asked again every ``repeat_s`` until answered.
2. The GCS answers with COMMAND_LONG MAV_CMD_ACCELCAL_VEHICLE_POS param1 = the same position; the vehicle acks
   it ACCEPTED (another position: FAILED, the question stands), collects ``pose_time`` s of samples in that
   pose, then asks for the next.
3. After the six: the 6-parameter fit (:func:`estimators.calibration.calibrate_accel`, offsets and scales -
   ArduPilot's model) of the six means; success writes INS_ACCOFFS_* / INS_ACCSCAL_*
   (:func:`backend.calibration.ardupilot_params.accel_parameters`) and sends "Calibration successful" and
   param1 = 16777215 (ACCELCAL_VEHICLE_POS_SUCCESS), a failure "Calibration FAILED" and 16777216, each
   ``final_repeats`` times a second apart (as ArduPilot repeats its result).

The simulator follows the prompts: in each asked pose its accelerometer reads gravity through its own error
model (the flight's true ``accel_offset`` and ``accel_matrix``, ``calibrated = matrix @ (raw - offset)``) plus
white noise - the operator turned it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from backend.calibration.ardupilot_params import accel_parameters
from estimators.calibration import STANDARD_GRAVITY, calibrate_accel

FloatArray = np.ndarray
SUCCESS, FAILED = 16777215, 16777216  # ACCELCAL_VEHICLE_POS_SUCCESS / _FAILED
POSITIONS: dict[int, tuple[str, tuple[float, float, float]]] = {
    # position -> (ArduPilot's words, the specific force a perfect sensor reads in that pose, m/s^2 body FRD)
    1: ("level", (0.0, 0.0, -STANDARD_GRAVITY)),
    2: ("on its LEFT side", (0.0, STANDARD_GRAVITY, 0.0)),  # left wing down: +y (right) points up
    3: ("on its RIGHT side", (0.0, -STANDARD_GRAVITY, 0.0)),
    4: ("nose DOWN", (-STANDARD_GRAVITY, 0.0, 0.0)),  # nose down: +x points down, reads -g on x
    5: ("nose UP", (STANDARD_GRAVITY, 0.0, 0.0)),
    6: ("on its BACK", (0.0, 0.0, STANDARD_GRAVITY)),
}


def prompt(position: int) -> str:
    """ArduPilot's STATUSTEXT asking for ``position``."""
    return f"Place vehicle {POSITIONS[position][0]} and press any key."


@dataclass(frozen=True)
class DialogueSettings:
    """pose_time: s of samples per pose; repeat_s: s between two asks of an unanswered pose (and between the
    final result's repeats); final_repeats: how many times the result is sent; noise: m/s^2 per-sample white
    noise of the accelerometer; rate: Hz of the samples."""

    pose_time: float = 0.6
    repeat_s: float = 1.0
    final_repeats: int = 3
    noise: float = 0.02
    rate: float = 200.0


@dataclass
class Send:
    """Something the vehicle sends now: a position request or result (``position``, a MAV_CMD_ACCELCAL_VEHICLE_POS
    param1) with a STATUSTEXT (``text`` at MAV_SEVERITY ``severity``, None: none)."""

    position: int
    text: str | None = None
    severity: int = 2  # MAV_SEVERITY_CRITICAL, as ArduPilot sends its prompts and result


@dataclass
class AccelDialogue:
    """One run of the 6-position calibration (module docstring). ``tick(t)`` says what to send at sim time ``t``;
    ``answer(position, t)`` takes the GCS's confirmation and gives the MAV_RESULT to ack it with. Once ``done``,
    ``params`` holds the INS_ACC* of a success (None after a failure) and ``reason`` why it failed."""

    offset: FloatArray  # the true sensor error: calibrated = matrix @ (raw - offset)
    matrix: FloatArray
    start: float  # s, sim time the calibration was started
    rng: np.random.Generator
    settings: DialogueSettings = field(default_factory=DialogueSettings)
    asked: int = 1
    collecting_until: float | None = None
    next_ask: float = 0.0
    means: list[FloatArray] = field(default_factory=list)
    result: int | None = None  # SUCCESS / FAILED once fitted
    finals_sent: int = 0
    params: dict[str, float] | None = None
    reason: str | None = None

    def __post_init__(self) -> None:
        self.next_ask = self.start

    @property
    def done(self) -> bool:
        """The result has been sent as often as ArduPilot sends it."""
        return self.result is not None and self.finals_sent >= self.settings.final_repeats

    def tick(self, t: float) -> list[Send]:
        """What the vehicle sends at ``t``: a pose asked (again), or the result (again)."""
        if self.collecting_until is not None and t >= self.collecting_until:
            self.collecting_until = None
            if self.asked == len(POSITIONS):
                self._fit()
            else:
                self.asked += 1
            self.next_ask = t
        if self.collecting_until is not None or t < self.next_ask or self.done:
            return []
        self.next_ask = t + self.settings.repeat_s
        if self.result is None:
            return [Send(self.asked, prompt(self.asked))]
        self.finals_sent += 1
        text = "Calibration successful" if self.result == SUCCESS else "Calibration FAILED"
        return [Send(self.result, text if self.finals_sent == 1 else None)]

    def answer(self, position: int, t: float) -> bool:
        """The GCS placed the vehicle in ``position`` at ``t``: True (ack ACCEPTED) when it is the pose asked."""
        if self.result is not None or self.collecting_until is not None or position != self.asked:
            return False
        self.means.append(self._collect(position))
        self.collecting_until = t + self.settings.pose_time
        return True

    def _collect(self, position: int) -> FloatArray:
        """The mean of ``pose_time`` s of raw samples in ``position``: raw = matrix^-1 f + offset, plus noise."""
        n = max(1, int(self.settings.pose_time * self.settings.rate))
        raw = np.linalg.solve(self.matrix, np.asarray(POSITIONS[position][1])) + self.offset
        return raw + self.rng.normal(0.0, self.settings.noise, (n, 3)).mean(axis=0)

    def _fit(self) -> None:
        fit = calibrate_accel(np.asarray(self.means), orientation_means=True)
        if fit.accepted:
            self.result, self.params = SUCCESS, accel_parameters(fit.offset, fit.matrix)
        else:
            self.result, self.reason = FAILED, fit.reason


__all__ = ["FAILED", "POSITIONS", "SUCCESS", "AccelDialogue", "DialogueSettings", "Send", "prompt"]
