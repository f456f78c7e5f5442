"""The log's UTC (FlightLog.utc_offset): GPS week time less the leap seconds, SYSTEM_TIME, ULog time_utc_usec,
a tlog's arrival clock; every shared log dated plausibly; the magnetic model dated by it (analysis, ingest,
replay) whatever day the test runs."""

from __future__ import annotations

import dataclasses
import math
import struct
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

import backend.geomag
from backend.analysis import declination_for
from backend.flights.summary import start_utc, tlog_start_utc
from backend.geomag import WMM_SOURCE, declination_rad
from backend.ingest import Ingest
from backend.link.decode import GpsSample, Heartbeat, UtcTime, gps_week_to_unix, mavlink
from backend.link.logs import DFReader, read_log  # (pymavlink through backend.link: its MAVLink 2 dialect)
from backend.link.replay import replay_records
from backend.link.spec import mavutil
from backend.store import StateStore
from estimators.samples import ImuSample, MagSample

GPS_EPOCH = datetime(1980, 1, 6, tzinfo=UTC)

# file -> (utc_source, the vehicle's UTC at the first IMU sample to the second, what says it is plausible)
DATES = {
    "logs/ardupilot-copter-realflight-dronekit-log171.bin": ("GPS", "2015-11-21T23:43:51"),  # added 2015-11-25
    "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin": ("GPS", "2014-12-05T10:37:38"),  # its file name
    "logs/ardupilot-copter-realflight-ubc-mission2.tlog": ("SYSTEM_TIME", "2018-09-25T22:36:48"),  # 15-36-53 PDT
    "logs/ardupilot-quadplane-sitl-uavlogviewer-vtol.tlog": ("SYSTEM_TIME", "2018-08-08T14:05:45"),  # SITL: its run's
    "logs/px4-quad-realflight-cubeorange-hop.ulg": ("vehicle_gps_position", "2024-02-24T19:51:00"),  # 19_51_00.ulg
    "logs/ardupilot-sub-realdive-ardusub-small.bin": (None, None),  # underwater: no GPS, no date
    "sitl/arduplane_sitl_flight.BIN.gz": ("GPS", "2026-12-12T20:39:26"),  # SITL: the host's date (its tlog's)
    "sitl/arduplane_sitl_flight.tlog": ("SYSTEM_TIME", "2026-12-12T20:38:04"),
    "sitl/arduplane_sitl_takeoff_speedup.tlog.gz": ("SYSTEM_TIME", "2026-12-12T20:43:56"),
}


@pytest.fixture(scope="module")
def logs(shared_data: Path) -> dict:
    return {name: read_log(shared_data / name) for name in DATES}


def gps_week_ms(gps_scale_unix: int) -> tuple[int, int]:
    """GPS week and ms of week of a time on the GPS scale counted in s from 1970."""
    s = gps_scale_unix - int(GPS_EPOCH.timestamp())
    return s // 604_800, s % 604_800 * 1000


def test_gps_week_time_less_the_leap_seconds_of_its_date():
    when = GPS_EPOCH + timedelta(weeks=2448, milliseconds=592_784_200) - timedelta(seconds=18)
    assert gps_week_to_unix(2448, 592_784_200) == pytest.approx(when.timestamp(), abs=1e-6)
    assert gps_week_to_unix(1821, 470_249_000) == pytest.approx(  # 2014: 16 s
        (GPS_EPOCH + timedelta(weeks=1821, milliseconds=470_249_000) - timedelta(seconds=16)).timestamp(), abs=1e-6)
    new_year_2017 = int(datetime(2017, 1, 1, tzinfo=UTC).timestamp())
    assert gps_week_to_unix(*gps_week_ms(new_year_2017 - 1 + 17)) == new_year_2017 - 1  # the last second at 17 s
    assert gps_week_to_unix(*gps_week_ms(new_year_2017 + 18)) == new_year_2017  # the first at 18 s
    assert gps_week_to_unix(0, 1000) is None and gps_week_to_unix(2000, 604_800_000) is None


@pytest.mark.parametrize("name", DATES)
def test_every_shared_log_is_dated_by_its_vehicle(logs, shared_data, name):
    log = logs[name]
    source, start = DATES[name]
    assert log.utc_source == source
    first = log.utc(float(log.sensors.imu_t[0]))
    if start is None:
        assert log.utc_offset is None and first is None and start_utc(log) is None
        return
    assert first.isoformat()[:19] == start
    summary_start = start_utc(log)
    if log.format == "tlog":  # the summary keeps a tlog's arrival time: the vehicle's agrees within 20 s
        assert summary_start == tlog_start_utc(log.source, log.compressed)
        arrival = datetime.fromisoformat(summary_start)
        assert abs((arrival - first).total_seconds()) < 20.0
    else:
        assert summary_start == first.isoformat().replace("+00:00", "Z")


@pytest.mark.parametrize("name", ["logs/ardupilot-copter-realflight-dronekit-log171.bin",
                                  "logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"])
def test_an_old_dataflash_logs_utc_is_its_gps_week_and_time_of_week(logs, shared_data, name):
    """Old TimeMS logs: the GPS TimeMS is the time of week, Week the week, T the boot time (pymavlink's
    DFReader reading; leap seconds by hand: 17 s in 2015-16, 16 s before)."""
    reader = DFReader.DFReader_binary(str(shared_data / name))
    offsets = []
    while (msg := reader.recv_match(type="GPS")) is not None:
        if msg.Status >= 2 and msg.Week > 0:
            gps = GPS_EPOCH + timedelta(weeks=msg.Week, milliseconds=msg.TimeMS)
            leap = 17 if gps >= datetime(2015, 7, 1, tzinfo=UTC) else 16
            offsets.append((gps - timedelta(seconds=leap)).timestamp() - msg.T * 1e-3)
    assert logs[name].utc_offset == pytest.approx(float(np.median(offsets)), abs=1e-6)


def test_a_modern_dataflash_logs_utc_is_its_gwk_and_gms(logs, shared_data, tmp_path):
    import gzip

    path = tmp_path / "sitl.BIN"
    path.write_bytes(gzip.decompress((shared_data / "sitl/arduplane_sitl_flight.BIN.gz").read_bytes()))
    reader = DFReader.DFReader_binary(str(path))
    offsets = []
    while (msg := reader.recv_match(type="GPS")) is not None:
        if msg.I == 0 and msg.Status >= 2:
            utc = GPS_EPOCH + timedelta(weeks=msg.GWk, milliseconds=msg.GMS) - timedelta(seconds=18)
            offsets.append(utc.timestamp() - msg.TimeUS * 1e-6)
    assert logs["sitl/arduplane_sitl_flight.BIN.gz"].utc_offset == pytest.approx(float(np.median(offsets)), abs=1e-6)


def test_a_ulogs_utc_is_its_gps_time_utc_usec(logs, shared_data):
    name = "logs/px4-quad-realflight-cubeorange-hop.ulg"
    gps = ULog(str(shared_data / name), message_name_filter_list=["vehicle_gps_position"]).data_list[0].data
    offsets = (gps["time_utc_usec"] - gps["timestamp"]) * 1e-6  # (no timestamp_sample in this log)
    assert logs[name].utc_offset == pytest.approx(float(np.median(offsets)), abs=1e-6)


def test_a_tlogs_utc_is_its_system_time(logs, shared_data):
    name = "logs/ardupilot-copter-realflight-ubc-mission2.tlog"  # (no reboot: the boot clock is the time base)
    conn = mavutil.mavlink_connection(str(shared_data / name))
    offsets = []
    while (msg := conn.recv_match(type="SYSTEM_TIME")) is not None:
        if msg.get_srcSystem() == 1 and msg.time_unix_usec:
            offsets.append(msg.time_unix_usec * 1e-6 - msg.time_boot_ms * 1e-3)
    assert logs[name].utc_offset == pytest.approx(float(np.median(offsets)), abs=1e-6)


def write_tlog(path: Path, messages: list, t0_us: int = 1_700_000_000_000_000) -> None:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    with path.open("wb") as f:
        for i, msg in enumerate(messages):
            f.write(struct.pack(">Q", t0_us + i * 100_000) + msg.pack(mav))


def test_a_tlog_without_vehicle_time_is_dated_by_its_arrival_clock(tmp_path):
    heartbeat = mavlink.MAVLink_heartbeat_message(16, 3, 0, 0, 4, 3)
    unset, implausible = (mavlink.MAVLink_system_time_message(us, 1500) for us in (0, 500_000_000_000_000))
    imu = [mavlink.MAVLink_raw_imu_message(1_000_000 + 100_000 * i, 0, 0, -1000, 0, 0, 0, 200, 0, -500)
           for i in range(10)]
    path = tmp_path / "no_vehicle_time.tlog"
    write_tlog(path, [heartbeat, unset, implausible, *imu[:5], heartbeat, *imu[5:], heartbeat])
    for reference in (False, True):
        log = read_log(path, reference=reference)
        assert log.utc_source == "GCS" and log.rejected == {"utc:implausible": 1}
        # the heartbeats take the vehicle's latest clock reading (1.5 s arriving at 1.7e9 + 0.8 s, 1.9 s at 1.4 s)
        assert log.utc_offset == pytest.approx(1_700_000_000 - 0.6, abs=0.11)


def test_an_old_logs_declination_is_that_of_its_date_whatever_day_it_runs(logs, monkeypatch):
    log = logs["logs/ardupilot-copter-realflight-dronekit-log171.bin"]  # no declination of its own (AUTODEC)
    when = log.utc(float(log.sensors.gps_t[0]))
    lat, lon, alt = log.sensors.gps_lla[0]
    expected = declination_rad(lat, lon, alt, when)
    assert math.degrees(expected) == pytest.approx(12.39, abs=0.01)  # WMM2015 at CMAC, November 2015
    for today in (datetime(2026, 12, 17, tzinfo=UTC), datetime(2041, 3, 1, tzinfo=UTC)):
        monkeypatch.setattr(backend.geomag, "datetime", frozen_datetime(today))
        assert declination_for(log) == {"rad": expected, "source": WMM_SOURCE}
    undated = dataclasses.replace(log, utc_offset=None, utc_source=None)  # no UTC: the model dated today
    assert declination_for(undated)["rad"] == pytest.approx(declination_rad(lat, lon, alt, today), abs=1e-12)
    assert abs(math.degrees(declination_for(undated)["rad"] - expected)) > 0.5


def frozen_datetime(today: datetime) -> type[datetime]:
    """A stand-in for geomag's ``datetime`` whose now() is a fixed day."""

    class Frozen(datetime):
        @classmethod
        def now(cls, tz=None) -> datetime:
            return today

    return Frozen


LAT, LON, ALT = -35.3632, 149.1652, 584.0


def ingest_declination(records: list) -> dict:
    store = StateStore()
    ingest = Ingest(store)
    for r in records:
        ingest.on_record(r)
    assert ingest.errors == 0
    return store.snapshot()["declination"]


def test_the_ingest_dates_the_model_by_the_vehicles_utc_else_now():
    beat = Heartbeat(0.0, 1, 1, 16, 3, 0, 0, False)
    fix = GpsSample(10.0, LAT, LON, ALT, np.zeros(3), 1.0, 1.5, 0.1)
    in_2015 = datetime(2015, 11, 21, tzinfo=UTC)
    dated = ingest_declination([beat, UtcTime(5.0, in_2015.timestamp() - 10.0 + 5.0, "GPS"), fix])
    assert dated == {"rad": pytest.approx(declination_rad(LAT, LON, ALT, in_2015), abs=1e-12), "source": WMM_SOURCE}
    now = ingest_declination([beat, fix])
    assert now["rad"] == pytest.approx(declination_rad(LAT, LON, ALT, datetime.now(UTC)), abs=1e-6)


def test_a_replay_hands_the_logs_utc_before_its_sensors_and_the_ingest_uses_it(logs):
    log = logs["logs/ardupilot-plane-realflight-erle-pxf-20141205.bin"]  # no declination of its own
    records = replay_records(log)
    utc = [i for i, r in enumerate(records) if isinstance(r, UtcTime)]
    first_sensor = next(i for i, r in enumerate(records) if isinstance(r, ImuSample | MagSample | GpsSample))
    assert len(utc) == 1 and utc[0] < first_sensor
    assert records[utc[0]].unix - records[utc[0]].t == pytest.approx(log.utc_offset, abs=1e-6)
    assert records[utc[0]].source == "GPS"
    replayed = ingest_declination(records)
    assert replayed == {"rad": pytest.approx(declination_for(log)["rad"], abs=1e-9), "source": WMM_SOURCE}
