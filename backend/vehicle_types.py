"""Which estimator settings suit which vehicle: the one rule used for live links, replays and
``wingbeat analyze`` (so a log replayed in the dashboard is estimated as ``analyze`` estimates it).

The vehicle type is MAVLink's MAV_TYPE (a HEARTBEAT's ``type``; for a DataFlash log, from the firmware
name; for a ULog, its MAV_TYPE parameter).
"""

from __future__ import annotations

from estimators.attitude import AttitudeSettings
from estimators.periodic import WingbeatSettings
from estimators.pipeline import PipelineSettings

MAV_TYPE_FIXED_WING = 1
MAV_TYPE_FLAPPING_WING = 16
#: wings fly where they point: fixed wing, flapping wing, VTOL tailsitters (duo, quad), tiltrotor
WINGED_MAV_TYPES = (MAV_TYPE_FIXED_WING, MAV_TYPE_FLAPPING_WING, 19, 20, 21)


def pipeline_settings_for(mav_type: int | None, declination: float = 0.0) -> PipelineSettings:
    """Pipeline settings for a vehicle of ``mav_type`` (None: unknown) flown with ``declination`` (rad,
    east positive): the periodic-equivalent correction (and no vertical GPS acceleration in the attitude
    filter's gravity reference) only for a flapping wing - on a rotor or a fixed wing the wingbeat tracker
    would chase vibration, and a climb-out's vertical acceleration must be removed; heading from the GPS
    course (used only when no magnetometer is logged) only for wings."""
    flapping = mav_type == MAV_TYPE_FLAPPING_WING
    attitude = AttitudeSettings(declination=declination, gps_vertical=not flapping,
                                gps_heading=mav_type in WINGED_MAV_TYPES)
    return PipelineSettings(attitude=attitude, periodic=WingbeatSettings() if flapping else None)
