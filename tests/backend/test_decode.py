"""Message decoders against hand-computed conversions, on synthetic messages (no shared data)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from backend.link.decode import (
    DataflashDecoder,
    Declination,
    Heartbeat,
    MavlinkDecoder,
    MavlinkDecoderSettings,
    MavlinkRouter,
    OnboardAttitude,
    OnboardLocal,
    OnboardPosition,
    TruthState,
    UlogDecoder,
    VehicleTag,
    mavlink,
)
from estimators import quaternion
from estimators.samples import BaroSample, GpsSample, ImuSample, MagSample

G = 9.80665


def wire(msg, sysid: int = 1, compid: int = 1, wall: float | None = None):
    """The message as a receiver sees it: packed by (sysid, compid), parsed back by pymavlink."""
    parsed = mavlink.MAVLink(None).decode(bytearray(msg.pack(mavlink.MAVLink(None, srcSystem=sysid,
                                                                             srcComponent=compid))))
    if wall is not None:
        parsed._timestamp = wall
    return parsed


def heartbeat(autopilot: int = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mav_type: int = 1, base_mode: int = 0):
    return mavlink.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, 7, 4, 3)


def raw_imu(usec: int, zacc: int = -1000, mag: tuple[int, int, int] = (200, -50, -500)):
    return mavlink.MAVLink_raw_imu_message(usec, 10, -20, zacc, 10, -20, 30, *mag)


def attitude(ms: int, roll: float = 0.1, pitch: float = -0.2, yaw: float = 1.0):
    return mavlink.MAVLink_attitude_message(ms, roll, pitch, yaw, 0.0, 0.0, 0.0)


def gps_raw(usec: int, fix: int = 3, alt_mm: int = 584_090, h_acc: int = 0, eph: int = 121, vel: int = 500,
            cog: int = 9000):
    return mavlink.MAVLink_gps_raw_int_message(usec, fix, -353632622, 1491652374, alt_mm, eph, 200, vel, cog, 10,
                                               0, h_acc, 0, 0)


def of_type(records, kind):
    return [r for r in records if isinstance(r, kind)]


def ready_decoder(**settings) -> MavlinkDecoder:
    """A decoder that has seen the ArduPilot vehicle's heartbeat and a clock (t = 1 s)."""
    dec = MavlinkDecoder(MavlinkDecoderSettings(**settings))
    dec.decode(wire(heartbeat()))
    dec.decode(wire(attitude(1000)))
    return dec


def test_raw_imu_is_scaled_milli_units_on_ardupilot():
    dec = ready_decoder()
    out = dec.decode(wire(raw_imu(2_000_000)))
    (imu,), (mag,) = of_type(out, ImuSample), of_type(out, MagSample)
    assert imu.t == 2.0
    np.testing.assert_allclose(imu.accel, [0.010 * G, -0.020 * G, -G])  # mG -> m/s^2 specific force
    np.testing.assert_allclose(imu.gyro, [0.010, -0.020, 0.030])  # mrad/s -> rad/s
    np.testing.assert_allclose(mag.field, [0.2, -0.05, -0.5])  # mGauss -> gauss


def test_messages_wait_for_the_vehicle_heartbeat_and_gcs_is_ignored():
    dec = MavlinkDecoder()
    assert dec.decode(wire(raw_imu(1_000_000))) == []
    assert dec.decode(wire(heartbeat(mavlink.MAV_AUTOPILOT_INVALID, mav_type=6), sysid=255, compid=190)) == []
    assert dec.decode(wire(raw_imu(1_100_000), sysid=255)) == []  # not the vehicle
    out = dec.decode(wire(heartbeat(base_mode=mavlink.MAV_MODE_FLAG_SAFETY_ARMED)))
    assert [r.t for r in of_type(out, ImuSample)] == [1.0]  # the held sample, on the vehicle's clock
    (hb,) = of_type(out, Heartbeat)
    assert (hb.sysid, hb.autopilot, hb.armed, hb.custom_mode) == (1, 3, True, 7)
    assert dec.vehicle == (1, 1) and dec.ignored[255] == 2


def test_imu_source_preference_and_raw_imu_only_on_ardupilot():
    dec = MavlinkDecoder()
    dec.decode(wire(mavlink.MAVLink_scaled_imu2_message(1000, 0, 0, -1000, 0, 0, 0, 1, 1, 1)))
    out = dec.decode(wire(raw_imu(1_000_000, zacc=-990)))
    out += dec.decode(wire(heartbeat()))
    assert dec.imu_source == "RAW_IMU"
    assert [s.accel[2] for s in of_type(out, ImuSample)] == [pytest.approx(-0.990 * G)]  # SCALED_IMU2 unused
    px4 = MavlinkDecoder()
    px4.decode(wire(raw_imu(1_000_000)))
    px4.decode(wire(mavlink.MAVLink_scaled_imu2_message(1000, 0, 0, -1000, 0, 0, 0, 1, 1, 1)))
    px4.decode(wire(heartbeat(mavlink.MAV_AUTOPILOT_PX4)))
    assert px4.imu_source == "SCALED_IMU2"  # a PX4 RAW_IMU is ADC counts


def test_highres_imu_is_si_and_zero_mag_is_rejected():
    dec = ready_decoder(imu_source="HIGHRES_IMU")
    msg = mavlink.MAVLink_highres_imu_message(3_000_000, 0.1, 0.2, -9.7, 0.01, 0.02, 0.03, 0.0, 0.0, 0.0,
                                              1000.0, 0.0, 0.0, 20.0, 0b111111111)
    out = dec.decode(wire(msg))
    (imu,) = of_type(out, ImuSample)
    np.testing.assert_allclose(imu.accel, [0.1, 0.2, -9.7], rtol=1e-6)
    assert of_type(out, MagSample) == [] and dec.rejected["mag:zero"] == 1


def test_scaled_pressure_hpa_and_centidegrees():
    dec = ready_decoder()
    (baro,) = dec.decode(wire(mavlink.MAVLink_scaled_pressure_message(1500, 945.0, 0.0, 2533)))
    assert isinstance(baro, BaroSample) and baro.t == 1.5
    assert baro.pressure == pytest.approx(94500.0) and baro.temperature == pytest.approx(25.33)


def test_gps_raw_int_climb_is_differenced_over_a_second_not_between_noisy_fixes():
    """A steady 1 m/s climb at 5 Hz with +-0.2 m of altitude noise: fix to fix that reads -1 +- 2 m/s
    (NED down), over the 1 s baseline -1 +- 0.4 m/s."""
    dec = ready_decoder()
    downs = []
    for k in range(15):
        t_us = 1_000_000 + 200_000 * k
        dec.decode(wire(attitude(t_us // 1000 + 50)))
        noise_mm = 200 if k % 2 else -200
        (fix,) = dec.decode(wire(gps_raw(t_us, alt_mm=584_090 + 200 * k + noise_mm)))
        downs.append(fix.vel_ned[2])
    assert downs[0] == 0.0  # the first fix has nothing to difference against
    np.testing.assert_allclose(downs[5:], -1.0, atol=0.41)


def test_gps_raw_int_units_accuracies_and_climb():
    dec = ready_decoder(uere=2.0)
    (a,) = dec.decode(wire(gps_raw(900_000, h_acc=300)))
    assert isinstance(a, GpsSample) and a.t == pytest.approx(0.9)  # the fix time, within the lag window
    assert (a.lat, a.lon, a.alt) == (pytest.approx(-35.3632622), pytest.approx(149.1652374), pytest.approx(584.09))
    np.testing.assert_allclose(a.vel_ned, [0.0, 5.0, 0.0], atol=1e-12)  # 5 m/s on course 90 deg: east
    assert a.h_acc == pytest.approx(0.3)  # h_acc mm (MAVLink 2 extension)
    assert a.v_acc == pytest.approx(2.0 * 2.0)  # no v_acc: epv 200 = VDOP 2 times uere 2 m
    assert a.speed_acc == 0.0 and a.fix_type == 3  # unknown speed accuracy
    dec.decode(wire(attitude(1200)))
    (b,) = dec.decode(wire(gps_raw(1_100_000, alt_mm=585_090)))
    assert b.h_acc == pytest.approx(1.21 * 2.0)  # eph 121 = HDOP 1.21
    assert b.vel_ned[2] == pytest.approx(-1.0 / 0.2)  # climbed 1 m in 0.2 s: NED down velocity -5 m/s
    assert dec.decode(wire(gps_raw(1_100_000, alt_mm=585_090))) == [] and dec.rejected["gps:repeat"] == 1
    assert dec.decode(wire(gps_raw(0, fix=1))) == [] and dec.rejected["gps:no_fix"] == 1


def test_attitude_position_and_truth_records():
    dec = ready_decoder()
    (att,) = dec.decode(wire(attitude(2000, 0.1, -0.2, 1.0)))
    assert isinstance(att, OnboardAttitude) and att.source == "ATTITUDE"
    np.testing.assert_allclose(att.q, quaternion.from_euler(0.1, -0.2, 1.0), atol=1e-7)
    (aq,) = dec.decode(wire(mavlink.MAVLink_attitude_quaternion_message(2100, 0.0, 1.0, 0.0, 0.0, 0, 0, 0)))
    np.testing.assert_allclose(aq.q, [0.0, 1.0, 0.0, 0.0])
    (pos,) = dec.decode(wire(mavlink.MAVLink_global_position_int_message(2200, 492573170, -1232431046, 91620,
                                                                         -5100, 150, -250, 30, 8603)))
    assert isinstance(pos, OnboardPosition)
    assert (pos.lat, pos.lon, pos.alt) == (pytest.approx(49.257317), pytest.approx(-123.2431046), pytest.approx(91.62))
    np.testing.assert_allclose(pos.vel_ned, [1.5, -2.5, 0.3])
    (loc,) = dec.decode(wire(mavlink.MAVLink_local_position_ned_message(2300, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)))
    assert isinstance(loc, OnboardLocal)
    np.testing.assert_allclose(loc.pos_ned, [1.0, 2.0, -3.0], rtol=1e-6)
    (truth,) = dec.decode(wire(mavlink.MAVLink_simstate_message(0.1, -0.2, 1.0, 0, 0, -9.8, 0, 0, 0,
                                                                -353632634, 1491652375)))
    assert isinstance(truth, TruthState) and truth.t == pytest.approx(2.3)  # no time field: the clock
    np.testing.assert_allclose(truth.q, att.q, atol=1e-7)
    assert truth.lat == pytest.approx(-35.3632634) and truth.alt is None
    out = dec.decode(wire(mavlink.MAVLink_param_value_message(b"COMPASS_DEC", 0.2, 9, 1, 0)))
    assert of_type(out, Declination)[0].declination == pytest.approx(0.2)


def test_non_finite_values_are_rejected_and_counted():
    dec = ready_decoder()
    assert dec.decode(wire(mavlink.MAVLink_scaled_pressure_message(1500, float("nan"), 0.0, 2533))) == []
    assert dec.decode(wire(attitude(1600, roll=float("inf")))) == []
    dec.imu_source = "HIGHRES_IMU"
    nan_imu = mavlink.MAVLink_highres_imu_message(1_700_000, float("nan"), 0.0, -9.8, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4,
                                                  1000.0, 0.0, 0.0, 20.0, 0)
    out = dec.decode(wire(nan_imu))
    assert of_type(out, ImuSample) == [] and len(of_type(out, MagSample)) == 1  # the mag part is fine
    assert dec.rejected["baro:non_finite"] == 1
    assert dec.rejected["attitude:ATTITUDE:non_finite"] == 1
    assert dec.rejected["imu:non_finite"] == 1


def test_reboot_keeps_one_monotonic_time_base():
    dec = MavlinkDecoder()
    dec.decode(wire(heartbeat(), wall=100.0))
    times = []
    for ms, wall in [(10_000, 100.0), (12_000, 102.0), (500, 105.0), (1_500, 106.0)]:
        times += [r.t for r in of_type(dec.decode(wire(attitude(ms), wall=wall)), OnboardAttitude)]
    # after the reboot the clock continues from 12 s plus the 3 s receive gap
    np.testing.assert_allclose(times, [10.0, 12.0, 15.0, 16.0])
    assert dec.reboots == [12.0]
    (hb,) = dec.decode(wire(heartbeat(), wall=106.5))
    assert hb.t == 16.0  # no time field: the latest clock reading on the monotonic base


def test_settings_are_validated():
    with pytest.raises(ValueError, match="imu_source"):
        MavlinkDecoderSettings(imu_source="IMU9")
    with pytest.raises(ValueError, match="reboot_backstep"):
        MavlinkDecoderSettings(reboot_backstep=0.0)


# --------------------------------------------------------------------------- DataFlash
class DF(SimpleNamespace):
    """A stand-in for a DFReader message: ``get_type()`` and the logged fields as attributes."""

    def __init__(self, mtype: str, **fields) -> None:
        super().__init__(**fields)
        self._type = mtype

    def get_type(self) -> str:
        return self._type


def test_dataflash_units_instances_and_old_gps_time():
    dec = DataflashDecoder()
    (imu,) = dec.decode(DF("IMU", TimeMS=11460, GyrX=0.01, GyrY=0.0, GyrZ=0.0, AccX=0.0, AccY=0.0, AccZ=-9.8))
    assert isinstance(imu, ImuSample) and imu.t == pytest.approx(11.46)
    assert dec.decode(DF("IMU", TimeUS=1, I=1, GyrX=0, GyrY=0, GyrZ=0, AccX=0, AccY=0, AccZ=-9.8)) == []
    (mag,) = dec.decode(DF("MAG", TimeMS=11477, MagX=217, MagY=4, MagZ=-586, OfsX=-97, OfsY=118, OfsZ=213))
    np.testing.assert_allclose(mag.field, [0.217, 0.004, -0.586])  # mGauss -> gauss; offsets already applied
    (gps,) = dec.decode(DF("GPS", Status=3, TimeMS=392000000, T=11737, NSats=9, HDop=1.5, Lat=-35.36, Lng=149.16,
                           Alt=590.0, Spd=2.0, GCrs=180.0, VZ=0.5))
    assert gps.t == pytest.approx(11.737)  # boot time T, not the GPS time of week in TimeMS
    np.testing.assert_allclose(gps.vel_ned, [-2.0, 0.0, 0.5], atol=1e-12)
    assert (gps.h_acc, gps.v_acc) == (pytest.approx(1.5), 0.0)  # HDOP x uere 1 m; no VDOP: unknown


def test_dataflash_gps_waits_for_its_gpa_and_ekf_follows_ahrs_ekf_type():
    dec = DataflashDecoder()
    dec.decode(DF("PARM", TimeUS=1, Name="AHRS_EKF_TYPE", Value=3.0))
    fix = dict(I=0, Status=6, NSats=10, HDop=1.2, Lat=-35.0, Lng=149.0, Alt=584.0, Spd=0.0, GCrs=0.0, VZ=0.0)
    dec.decode(DF("GPA", TimeUS=100, I=0, HAcc=0.5, VAcc=0.7, SAcc=0.2))  # the log writes GPA records
    assert dec.decode(DF("GPS", TimeUS=200, **fix)) == []  # held for its GPA
    (gps,) = dec.decode(DF("GPA", TimeUS=200, I=0, HAcc=0.3, VAcc=0.4, SAcc=0.1))
    assert (gps.t, gps.h_acc, gps.v_acc, gps.speed_acc) == (pytest.approx(2e-4), 0.3, 0.4, 0.1)
    dec.decode(DF("GPS", TimeUS=400, **fix))
    assert len(dec.finish()) == 1  # the last fix, flushed at the end of the log
    ekf = dict(C=0, PN=1.0, PE=2.0, PD=3.0, VN=0.1, VE=0.2, VD=0.3)
    assert dec.decode(DF("NKF1", TimeUS=500, **ekf)) == []  # EKF2: not the EKF the vehicle flies on
    (loc,) = dec.decode(DF("XKF1", TimeUS=500, **ekf))
    assert loc.source == "XKF1"
    (truth,) = dec.decode(DF("SIM", TimeUS=600, Roll=0.0, Pitch=0.0, Yaw=90.0, Alt=584.0, Lat=-35.0, Lng=149.0,
                             Q1=0.0, Q2=0.0, Q3=0.0, Q4=2.0))
    np.testing.assert_allclose(truth.q, [0.0, 0.0, 0.0, 1.0])  # normalised


# --------------------------------------------------------------------------- ULog
def test_ulog_topics_and_rejections():
    n = 3
    topic = lambda name, **cols: SimpleNamespace(name=name, multi_id=0, data=cols)  # noqa: E731
    ts = np.array([1_000_000, 1_005_000, 1_010_000], dtype=np.uint64)
    combined = topic("sensor_combined", timestamp=ts,
                     **{f"gyro_rad[{i}]": np.zeros(n) for i in range(3)},
                     **{f"accelerometer_m_s2[{i}]": np.array([0.0, np.nan, 0.0]) if i == 0 else
                        np.full(n, -9.8 if i == 2 else 0.0) for i in range(3)},
                     accelerometer_timestamp_relative=np.array([0, 0, 2147483647]))
    gps = topic("vehicle_gps_position", timestamp=ts, timestamp_sample=np.zeros(n, dtype=np.uint64),
                lat=np.full(n, 336416535), lon=np.full(n, -1178254990), alt=np.full(n, 47790),
                vel_n_m_s=np.zeros(n), vel_e_m_s=np.zeros(n), vel_d_m_s=np.zeros(n), eph=np.full(n, 1.2),
                epv=np.full(n, 2.5), s_variance_m_s=np.full(n, 0.1), fix_type=np.array([0, 3, 3]))
    ulog = SimpleNamespace(data_list=[combined, gps], initial_parameters={"EKF2_MAG_DECL": 10.0},
                           logged_messages=[SimpleNamespace(timestamp=1_000_000, log_level=ord("6"), message="hi")],
                           start_timestamp=900_000)
    dec = UlogDecoder()
    out = dec.decode(ulog)
    assert [r.t for r in of_type(out, ImuSample)] == [1.0]
    assert dec.rejected["imu:non_finite"] == 1 and dec.rejected["imu:no_accel"] == 1
    fixes = of_type(out, GpsSample)
    assert len(fixes) == 2 and fixes[0].lat == pytest.approx(33.6416535) and fixes[0].alt == pytest.approx(47.79)
    assert dec.rejected["gps:no_fix"] == 1
    assert of_type(out, Declination)[0].declination == pytest.approx(math.radians(10.0))
    assert [r.t for r in out] == sorted(r.t for r in out)


def test_position_before_the_ekf_origin_is_rejected():
    """ArduPilot reports about (0, 0) (here 990 degE7, -343 degE7) until its EKF has an origin."""
    dec = ready_decoder()
    out = dec.decode(wire(mavlink.MAVLink_global_position_int_message(3000, 990, -343, 20, 20, 0, 0, 0, 0)))
    assert out == [] and dec.rejected["position:unset"] == 1


# --------------------------------------------------------------------------- several vehicles on one link
def scaled_pressure(ms: int, press: float = 945.0):
    return mavlink.MAVLink_scaled_pressure_message(ms, press, 0.0, 2533)


def test_router_keeps_interleaved_vehicles_apart_and_tags_only_the_switches():
    router = MavlinkRouter()
    wires = [wire(heartbeat(mav_type=16), sysid=1), wire(attitude(10_000), sysid=1),
             wire(heartbeat(mav_type=2), sysid=2), wire(attitude(500_000), sysid=2),
             wire(scaled_pressure(10_100), sysid=1), wire(scaled_pressure(10_200), sysid=1),
             wire(scaled_pressure(500_100), sysid=2), wire(attitude(10_300), sysid=1)]
    out = [r for w in wires for r in router.decode(w)]
    tags = [(i, r.sysid) for i, r in enumerate(out) if isinstance(r, VehicleTag)]
    assert [sysid for _, sysid in tags] == [1, 2, 1, 2, 1]  # one tag per change of vehicle, none in between
    owner, by_vehicle = None, {1: [], 2: []}
    for r in out:
        if isinstance(r, VehicleTag):
            owner = r.sysid
        else:
            by_vehicle[owner].append(r)
    assert all(isinstance(out[i + 1], Heartbeat | BaroSample | OnboardAttitude) for i, _ in tags)
    # a vehicle's first HEARTBEAT before any clock comes out at once (t 0): a booting vehicle is seen
    assert [r.t for r in out if isinstance(r, VehicleTag)] == pytest.approx([0.0, 0.0, 10.1, 500.1, 10.3])
    # each vehicle on its own clock: 500 s of vehicle 2 does not make vehicle 1's 10.1 s "go back"
    assert [type(r) for r in by_vehicle[1]] == [Heartbeat, OnboardAttitude, BaroSample, BaroSample, OnboardAttitude]
    assert [r.t for r in by_vehicle[1]] == pytest.approx([0.0, 10.0, 10.1, 10.2, 10.3])
    assert [type(r) for r in by_vehicle[2]] == [Heartbeat, OnboardAttitude, BaroSample]
    assert [r.t for r in by_vehicle[2]] == pytest.approx([0.0, 500.0, 500.1])
    assert [r.mav_type for r in of_type(out, Heartbeat)] == [16, 2]
    assert router.vehicles == {1: (1, 1), 2: (2, 1)}
    assert router.decoders[1].now == pytest.approx(10.3) and router.decoders[2].now == pytest.approx(500.1)
    assert not router.rejected and not router.ignored


def test_router_gcs_and_radio_never_become_vehicles_and_held_messages_wait_for_their_heartbeat():
    router = MavlinkRouter()
    gcs = heartbeat(mavlink.MAV_AUTOPILOT_INVALID, mav_type=mavlink.MAV_TYPE_GCS)
    assert router.decode(wire(gcs, sysid=255, compid=190)) == []
    assert router.decode(wire(attitude(1000), sysid=255, compid=190)) == []  # a bystander: not held
    assert router.decode(wire(heartbeat(mavlink.MAV_AUTOPILOT_INVALID, mav_type=0), sysid=51, compid=68)) == []
    assert router.decode(wire(attitude(2000), sysid=3)) == []  # held until vehicle 3 names its autopilot
    assert router.decode(wire(heartbeat(mavlink.MAV_AUTOPILOT_INVALID), sysid=3, compid=191)) == []  # companion
    assert router.decode(wire(attitude(2100), sysid=3, compid=191)) == []
    out = router.decode(wire(heartbeat(), sysid=3, compid=1))
    assert isinstance(out[0], VehicleTag) and out[0].sysid == 3 and out[0].t == 2.0
    assert [type(r) for r in out[1:]] == [OnboardAttitude, Heartbeat]  # the held message, then the heartbeat
    assert router.vehicles == {3: (3, 1)} and set(router.decoders) == {3}  # no decoder for 255 or 51
    assert router.ignored == {255: 2, 51: 1, 3: 2}  # the companion computer's two messages too
    assert router.decode(mavlink.MAVLink_bad_data(b"\xfd\x00", "bad CRC")) == []
    assert router.rejected == {"link:bad_data": 1}


def test_router_counters_sum_over_vehicles_and_each_detects_its_own_reboot():
    router = MavlinkRouter()
    for sysid in (1, 2):
        router.decode(wire(heartbeat(), sysid=sysid, wall=100.0))
    for ms1, ms2, wall in [(10_000, 20_000, 100.0), (12_000, 22_000, 102.0), (14_000, 500, 105.0)]:
        router.decode(wire(attitude(ms1), sysid=1, wall=wall))
        router.decode(wire(attitude(ms2), sysid=2, wall=wall))
    assert router.decoders[1].reboots == [] and router.decoders[2].reboots == [22.0]
    for sysid in (1, 2):
        assert router.decode(wire(scaled_pressure(30_000, float("nan")), sysid=sysid)) == []
    router.decode(wire(scaled_pressure(30_000, 0.0), sysid=2))
    assert router.rejected == {"baro:non_finite": 2, "baro:zero": 1}
    assert router.decoders[1].rejected == {"baro:non_finite": 1}


def test_router_with_a_sysid_decodes_only_that_vehicle():
    router = MavlinkRouter(MavlinkDecoderSettings(sysid=2))
    out = []
    for sysid in (1, 2, 1):
        out += router.decode(wire(heartbeat(), sysid=sysid))
        out += router.decode(wire(attitude(1000), sysid=sysid))
    assert [r.sysid for r in of_type(out, VehicleTag)] == [2] and len(of_type(out, OnboardAttitude)) == 1
    assert router.vehicles == {2: (2, 1)} and router.ignored == {1: 4}
