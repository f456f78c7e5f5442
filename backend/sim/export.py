"""Write a :class:`~backend.sim.simulate.SimResult` as CSV files plus a small meta.json.

Files (header row, SI units, ``t`` in s):

* ``imu.csv`` ``t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z`` (rad/s, m/s^2, raw)
* ``mag.csv`` ``t,mag_x,mag_y,mag_z`` (gauss, raw)
* ``baro.csv`` ``t,pressure,temperature`` (Pa, degC)
* ``gps.csv`` ``t,arrival_t,lat,lon,alt,vel_n,vel_e,vel_d,h_acc,v_acc,speed_acc`` (t = validity time)
* ``throttle.csv`` ``t,throttle``
* ``truth.csv`` attitude, rates, sensor and centroid motion, wingbeat, gyro bias at the IMU rate
* ``attitude_input.csv`` the ``wingbeat estimate attitude`` input:
  ``t,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,mag_x,mag_y,mag_z`` with the latest magnetometer
  sample held at each IMU time
* ``meta.json`` scenario, seed, origin, declination, field, fault window, sensor error truths
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from backend.sim.simulate import SimResult

XYZ = ("x", "y", "z")
NED = ("n", "e", "d")


def _write(path: Path, names: list[str], columns: list[np.ndarray]) -> Path:
    table = np.column_stack([np.asarray(c, dtype=np.float64).reshape(len(columns[0]), -1) for c in columns])
    if table.shape[1] != len(names):
        raise ValueError(f"{path.name}: {len(names)} names for {table.shape[1]} columns")
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.10g")
    return path


def _names(prefix: str, axes: tuple[str, ...] = XYZ) -> list[str]:
    return [f"{prefix}_{a}" for a in axes]


def held_mag(imu_t: np.ndarray, mag_t: np.ndarray, mag: np.ndarray) -> np.ndarray:
    """Magnetometer sample in force at each IMU time (latest with ``mag_t <= imu_t``; the first one
    before any has arrived)."""
    if mag_t.size == 0:
        raise ValueError("no magnetometer samples to hold at the IMU rate")
    idx = np.clip(np.searchsorted(mag_t, imu_t, side="right") - 1, 0, mag_t.size - 1)
    return mag[idx]


def write_csv(result: SimResult, out_dir: str | Path) -> list[Path]:
    """Write the result's CSV files and meta.json into ``out_dir`` (created); returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s, tr = result.sensors, result.truth
    imu_names = ["t", *_names("gyro"), *_names("acc")]
    paths = [
        _write(out / "imu.csv", imu_names, [s.imu_t, s.gyro, s.accel]),
        _write(out / "mag.csv", ["t", *_names("mag")], [s.mag_t, s.mag]),
        _write(out / "baro.csv", ["t", "pressure", "temperature"], [s.baro_t, s.pressure, s.temperature]),
        _write(out / "gps.csv",
               ["t", "arrival_t", "lat", "lon", "alt", *_names("vel", NED), "h_acc", "v_acc", "speed_acc"],
               [s.gps_t, result.gps_arrival_t, s.gps_lla, s.gps_vel, s.gps_acc]),
        _write(out / "throttle.csv", ["t", "throttle"], [s.throttle_t, s.throttle]),
        _write(out / "truth.csv",
               ["t", "qw", "qx", "qy", "qz", "roll", "pitch", "yaw", *_names("omega"), *_names("pos", NED),
                *_names("vel", NED), *_names("accel", NED), *_names("specific_force"),
                *_names("centroid_pos", NED), *_names("centroid_vel", NED), "heave", "wingbeat_freq",
                "wingbeat_phase", "throttle", "airspeed", "still", *_names("gyro_bias")],
               [tr.t, tr.q, tr.euler, tr.omega, tr.pos_ned, tr.vel_ned, tr.accel_ned, tr.specific_force,
                tr.centroid_pos_ned, tr.centroid_vel_ned, tr.heave, tr.wingbeat_freq, tr.wingbeat_phase,
                tr.throttle, tr.airspeed, tr.still, tr.gyro_bias]),
        _write(out / "attitude_input.csv", [*imu_names, *_names("mag")],
               [s.imu_t, s.gyro, s.accel, held_mag(s.imu_t, s.mag_t, s.mag)]),
    ]
    meta = {
        "scenario": result.scenario,
        "seed": result.seed,
        "origin_lla": tr.origin_lla.tolist(),
        "declination_rad": tr.declination,
        "mag_field_ned_gauss": tr.mag_field_ned.tolist(),
        "baro_fault_s": list(tr.baro_fault) if tr.baro_fault is not None else None,
        "sea_level_pressure_pa": tr.sea_level_pressure,
        "gps_dropouts_s": [list(w) for w in tr.gps_dropouts],
        "mag_spike_t_s": tr.mag_spike_t.tolist(),
        "gyro_bias_initial_rad_s": tr.gyro_bias[0].tolist(),
        "accel_offset_m_s2": tr.accel_offset.tolist(),
        "accel_matrix": tr.accel_matrix.tolist(),
        "mag_hard_iron_gauss": tr.mag_hard_iron.tolist(),
        "mag_soft_iron": tr.mag_soft_iron.tolist(),
        "mag_throttle_interference_gauss": tr.mag_throttle_interference.tolist(),
        "models": {"accel": "calibrated = accel_matrix @ (raw - accel_offset)",
                   "mag": "calibrated = mag_soft_iron @ (raw - mag_hard_iron)",
                   "gyro": "raw = omega + gyro_bias(t) + noise + vibration"},
    }
    meta_path = out / "meta.json"
    meta_path.write_text(json.dumps(meta, indent=2))
    return [*paths, meta_path]
