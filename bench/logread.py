"""Reading whole logs (issue 11): a one-hour 200 Hz simulated flight as .tlog and as DataFlash .bin.

For each file, in one run: pymavlink reading it (the anchor: ``mavlink_connection(path)`` + a
``recv_match()`` loop over every message), our columnar reader (framing/indexing plus every message
type decoded into column arrays), ``read_log`` (the FlightLog the app uses), and the whole ``wingbeat
analyze`` (a child process: start-up, read, estimate, write CSV + Parquet + metrics + report.png) with
its peak memory (the child's maximum resident set, from ``wait4``: analyze reads in its own process, so that
is the whole tree) against the file size; its steps (read, estimate, write) timed one by one in this process
beside the start-up (a child that only imports), and what writing its table costs as CSV and as Parquet
alone; beside the wall times, the CPU times of pymavlink's read and of the analyze child (on the shared
2-core machine the wall times swing with the other users' load, the CPU times much less). Goals: analyze
in at most 1/4 of pymavlink's read time (moonshot 1/10); peak memory at most 3x the file size. The
PX4 ULog of the shared data (pyulog, already columnar) is measured beside them.

The flight files are made once and kept in ``$WINGBEAT_BENCH_DIR`` (default /tmp/wingbeat-bench):
the .tlog is SimVehicle's own MAVLink stream (HEARTBEAT, SYS_STATUS, HIGHRES_IMU 200 Hz,
SCALED_PRESSURE, GPS_RAW_INT, ATTITUDE, GLOBAL_POSITION_INT, SIMSTATE) behind 8-byte receive times
(sim time on a fixed epoch); the .bin is written here from the same simulated flight in ArduPilot's
modern layout (FMT, then IMU, MAG, BARO, GPS, GPA, ATT, SIM records with TimeUS, and a firmware MSG).
Run: ``.venv/bin/python -m bench logread``.
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from bench import REPO_ROOT, shared_data

HOUR = 3600.0
EPOCH_US = 1_750_000_000_000_000  # receive time of sim t = 0 in the .tlog, us (Unix)
GPS_WEEK, GPS_WEEK_MS = 2380, 100_000_000  # GPS time of sim t = 0 in the .bin (week, ms of the week)
BENCH_DIR = Path(os.environ.get("WINGBEAT_BENCH_DIR", "/tmp/wingbeat-bench"))
GOAL_RATIO, MOONSHOT_RATIO, MEMORY_GOAL = 0.25, 0.10, 3.0

# DataFlash records written (ArduPilot's names and format characters): name -> (type id, format, columns)
DATAFLASH_FORMATS = {
    "IMU": (0x81, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "MAG": (0x82, "QBfff", "TimeUS,I,MagX,MagY,MagZ"),
    "BARO": (0x83, "QBffc", "TimeUS,I,Alt,Press,Temp"),
    "GPS": (0x84, "QBBIHBCLLefff", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ"),
    "GPA": (0x85, "QBCfff", "TimeUS,I,VDop,HAcc,VAcc,SAcc"),
    "ATT": (0x86, "QccC", "TimeUS,Roll,Pitch,Yaw"),
    "SIM": (0x87, "QccCfLL", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng"),
    "MSG": (0x88, "QZ", "TimeUS,Message"),
}


# --------------------------------------------------------------------------- the flight files
class _TlogWriter:
    """pymavlink's ``MAVLink.file``: each packet written behind its 8-byte big-endian receive time (us)."""

    def __init__(self, handle, vehicle) -> None:
        self.handle, self.vehicle = handle, vehicle

    def write(self, buf: bytes) -> None:
        stamp = EPOCH_US + int(round(self.vehicle.sim_time * 1e6))
        self.handle.write(struct.pack(">Q", stamp) + bytes(buf))


def write_tlog(flight, path: Path) -> None:
    """SimVehicle's stream of the whole flight as a .tlog (the link it opens only discards; nothing is sent
    to it: the packets go to the file)."""
    from backend.sim.vehicle import SimVehicle

    tmp = path.with_name(path.name + ".partial")
    with tmp.open("wb") as handle, SimVehicle(flight, "udpout:127.0.0.1:9") as vehicle:
        vehicle.conn.mav.file = _TlogWriter(handle, vehicle)
        vehicle.step_until(float(flight.sensors.imu_t[-1]) + 1.0)
    tmp.replace(path)


def _dataflash_dtype(name: str) -> np.dtype:
    from backend.link.dataflash_columns import NUMPY_OF_STRUCT
    from backend.link.logs import DFReader

    _, fmt, columns = DATAFLASH_FORMATS[name]
    fields = [("head", "u1", (3,))]
    for key, c in zip(columns.split(","), fmt, strict=True):
        code = DFReader.FORMAT_TO_STRUCT[c][0]
        fields.append((key, f"S{code[:-1]}" if code.endswith("s") else NUMPY_OF_STRUCT[code]))
    return np.dtype(fields)


def _records(name: str, t: np.ndarray, **values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(times s, (N, length) uint8 records) of one DataFlash type; scaled columns take raw integer values."""
    dtype = _dataflash_dtype(name)
    rec = np.zeros(t.size, dtype=dtype)
    rec["head"] = (0xA3, 0x95, DATAFLASH_FORMATS[name][0])
    rec["TimeUS"] = np.round(t * 1e6).astype(np.uint64)
    for key, v in values.items():
        rec[key] = v
    return t, rec.view(np.uint8).reshape(t.size, dtype.itemsize)


def write_dataflash(flight, path: Path) -> None:
    """The flight as an ArduPilot DataFlash log (module docstring)."""
    from backend.link.dataflash_columns import FMT_LENGTH, FMT_STRUCT, FMT_TYPE
    from estimators.geodesy import ned_to_lla

    s, tr = flight.sensors, flight.truth
    speed = np.hypot(s.gps_vel[:, 0], s.gps_vel[:, 1])
    course = np.mod(np.degrees(np.arctan2(s.gps_vel[:, 1], s.gps_vel[:, 0])), 360.0)
    deg = np.degrees(tr.euler)
    sim = np.arange(0, tr.t.size, max(1, int(round(tr.t.size / (tr.t[-1] - tr.t[0]) / 25.0))))  # 25 Hz
    truth_lla = ned_to_lla(tr.pos_ned[sim], tr.origin_lla)
    parts = [
        _records("MSG", s.imu_t[:1], Message=b"ArduPlane V4.7.0 (wingbeat sim)"),
        _records("IMU", s.imu_t, GyrX=s.gyro[:, 0], GyrY=s.gyro[:, 1], GyrZ=s.gyro[:, 2],
                 AccX=s.accel[:, 0], AccY=s.accel[:, 1], AccZ=s.accel[:, 2]),
        _records("MAG", s.mag_t, MagX=s.mag[:, 0] * 1e3, MagY=s.mag[:, 1] * 1e3, MagZ=s.mag[:, 2] * 1e3),
        _records("BARO", s.baro_t, Press=s.pressure, Temp=np.round(s.temperature * 100.0)),
        _records("GPS", s.gps_t, Status=3, GMS=GPS_WEEK_MS + np.round(s.gps_t * 1e3), GWk=GPS_WEEK, NSats=12,
                 HDop=100, Lat=np.round(s.gps_lla[:, 0] * 1e7),
                 Lng=np.round(s.gps_lla[:, 1] * 1e7), Alt=np.round(s.gps_lla[:, 2] * 100.0), Spd=speed, GCrs=course,
                 VZ=s.gps_vel[:, 2]),
        _records("GPA", s.gps_t, VDop=100, HAcc=s.gps_acc[:, 0], VAcc=s.gps_acc[:, 1], SAcc=s.gps_acc[:, 2]),
        _records("ATT", tr.t[sim], Roll=np.round(deg[sim, 0] * 100), Pitch=np.round(deg[sim, 1] * 100),
                 Yaw=np.round(np.mod(deg[sim, 2], 360.0) * 100)),
        _records("SIM", tr.t[sim], Roll=np.round(deg[sim, 0] * 100), Pitch=np.round(deg[sim, 1] * 100),
                 Yaw=np.round(np.mod(deg[sim, 2], 360.0) * 100), Alt=truth_lla[:, 2],
                 Lat=np.round(truth_lla[:, 0] * 1e7), Lng=np.round(truth_lla[:, 1] * 1e7)),
    ]
    formats = [FMT_STRUCT.pack(FMT_TYPE, FMT_LENGTH, b"FMT", b"BBnNZ", b"Type,Length,Name,Format,Columns")]
    for name, (ident, fmt, columns) in DATAFLASH_FORMATS.items():
        formats.append(FMT_STRUCT.pack(ident, _dataflash_dtype(name).itemsize, name.encode(), fmt.encode(),
                                       columns.encode()))
    t = np.concatenate([p[0] for p in parts])
    order = np.argsort(t, kind="stable")  # (GPA right after its GPS: same time, later part)
    lengths = np.concatenate([np.full(p[0].size, p[1].shape[1]) for p in parts])[order]
    starts = np.empty(order.size, dtype=np.int64)
    starts[order] = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    body = np.empty(int(lengths.sum()), dtype=np.uint8)
    first = 0
    for _, rec in parts:
        mine = starts[first:first + rec.shape[0]]
        body[mine[:, None] + np.arange(rec.shape[1])] = rec
        first += rec.shape[0]
    tmp = path.with_name(path.name + ".partial")
    with tmp.open("wb") as handle:
        for f in formats:
            handle.write(b"\xa3\x95\x80" + f)
        handle.write(body.tobytes())
    tmp.replace(path)


def flight_files(duration: float = HOUR) -> tuple[Path, Path]:
    """The .tlog and .bin of the simulated flight (seed 0, circuit), made when absent."""
    BENCH_DIR.mkdir(parents=True, exist_ok=True)
    tlog, dataflash = BENCH_DIR / f"circuit-{duration:.0f}s.tlog", BENCH_DIR / f"circuit-{duration:.0f}s.bin"
    if not (tlog.is_file() and dataflash.is_file()):
        from backend.sim import simulate

        print(f"simulating a {duration:.0f} s circuit and writing its logs to {BENCH_DIR} (once) ...", flush=True)
        flight = simulate("circuit", seed=0, duration=duration)
        if not dataflash.is_file():
            write_dataflash(flight, dataflash)
        if not tlog.is_file():
            write_tlog(flight, tlog)
    return tlog, dataflash


# --------------------------------------------------------------------------- measurements
def pymavlink_read(path: Path) -> tuple[int, float, float]:
    """(messages, s, CPU s) of pymavlink reading every message of ``path`` with a recv_match loop (the anchor)."""
    import contextlib
    import io

    from backend.link.decode import mavutil

    start, cpu = time.perf_counter(), time.process_time()
    with contextlib.redirect_stderr(io.StringIO()):
        conn = mavutil.mavlink_connection(str(path))
    n = 0
    while conn.recv_match() is not None:
        n += 1
    conn.close()
    return n, time.perf_counter() - start, time.process_time() - cpu


def columnar_read(path: Path) -> tuple[int, float]:
    """(messages, s) of our reader framing/indexing ``path`` and decoding every message type into columns."""
    from backend.link import dataflash_columns, tlog_columns

    start = time.perf_counter()
    if path.suffix == ".tlog":
        frames = tlog_columns.read_tlog(path)
        names = [n for n in frames.counts() if n != "BAD_DATA" and not n.startswith("UNKNOWN_")]
        n = sum(frames.columns(name).size for name in names)
    else:
        index = dataflash_columns.read_dataflash(path)
        n = sum(index.columns(name).size for name in index.name_to_id)
    return n, time.perf_counter() - start


def read_log_seconds(path: Path) -> float:
    """s of ``read_log`` (the FlightLog the app and analyze use)."""
    return analyze_split(path, None)[0][0]


def analyze_split(path: Path, out: Path | None) -> list[tuple[float, float]]:
    """(s, CPU s of this process's threads) of each of ``wingbeat analyze``'s steps run here in turn:
    ``read_log``, ``analyze_log`` (the pipeline and the metrics) and ``write_analysis`` into ``out`` (CSV,
    Parquet, metrics, report.png); without ``out`` only the read."""
    from backend.analysis import analyze_log, write_analysis
    from backend.link.logs import read_log

    times = []

    def timed(step: Any) -> Any:
        start, cpu = time.perf_counter(), time.process_time()
        value = step()
        times.append((time.perf_counter() - start, time.process_time() - cpu))
        return value

    log = timed(lambda: read_log(path))
    if out is not None:
        result = timed(lambda: analyze_log(log))
        timed(lambda: write_analysis(result, out))
    return times


# Runs argv (sys.argv[1:]) to its end; prints "wall s, CPU s (user + system), peak resident MB, exit status" of it
_LAUNCHER = """import os, subprocess, sys, time
start = time.perf_counter()
proc = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
_, status, usage = os.wait4(proc.pid, 0)
print(time.perf_counter() - start, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0,
      os.waitstatus_to_exitcode(status))
"""


def child(argv: list[str]) -> tuple[float, float, float, int]:
    """(wall s, CPU s of all its threads, peak resident MB, exit status) of a child process run to its end, its
    CPU time and peak from ``wait4``.

    Started by a small launcher process, not from here: a process started by this one (vfork and exec)
    begins its maximum resident set at this process's own high-water mark - hundreds of MB once pymavlink
    and the in-process steps have read an hour's log - so that figure would be this process's, not the
    child's."""
    launcher = subprocess.run([sys.executable, "-c", _LAUNCHER, *argv], cwd=REPO_ROOT, capture_output=True,
                              text=True, check=True)
    wall, cpu, peak, status = launcher.stdout.split()
    return float(wall), float(cpu), float(peak), int(status)


def write_seconds(out: Path) -> tuple[float, float]:
    """(s writing states.csv, s writing states.parquet) of analyze's table in ``out`` (read back from its
    Parquet), each written again to a scratch file: what the two formats cost of the whole analyze."""
    import pyarrow.parquet as pq

    from backend.tables import write_csv, write_parquet

    table = pq.read_table(out / "states.parquet")
    columns = {n: np.asarray(table.column(n).to_numpy()) for n in table.column_names}
    columns = {n: v.astype(str) if v.dtype == object else v for n, v in columns.items()}
    times = []
    for write, name in ((write_csv, "scratch.csv"), (write_parquet, "scratch.parquet")):
        start = time.perf_counter()
        write(out / name, columns)
        times.append(time.perf_counter() - start)
        (out / name).unlink()
    return times[0], times[1]


def warm_up(tlog: Path, dataflash: Path) -> None:
    """Compile (and cache) the numba kernels outside the timings: ``wingbeat analyze`` of a short copy of each
    file, read as the readers read files (a read-only memory map: numba compiles that signature apart), which
    compiles the readers' kernels and the estimators' (stale in the cache after any edit of their source
    file; compiling them is some 20 s of a loaded 2-core machine, once per install or edit, not per log)."""
    for path in (tlog, dataflash):
        head = BENCH_DIR / f"head{path.suffix}"
        head.write_bytes(path.read_bytes()[:2_000_000])
        out = BENCH_DIR / f"head-{path.suffix[1:]}"
        *_, status = child([str(Path(sys.executable).with_name("wingbeat")), "analyze", str(head), "-o", str(out)])
        if status != 0:
            raise RuntimeError(f"wingbeat analyze {head} failed with status {status}")
        head.unlink()


def run() -> dict:
    """Print the table; returns the figures."""
    load_start = os.getloadavg()[0]
    tlog, dataflash = flight_files()
    warm_up(tlog, dataflash)
    python = sys.executable
    wingbeat = str(Path(python).with_name("wingbeat"))
    baseline_s, baseline_cpu, baseline_mb, _ = child([python, "-c", "import backend.analysis, backend.cli"])
    rows = {}
    for path in (tlog, dataflash):
        size_mb = path.stat().st_size / 1e6
        n_ref, ref_s, ref_cpu = pymavlink_read(path)
        n_ours, ours_s = columnar_read(path)
        (log_s, log_cpu), (estimate_s, estimate_cpu), (write_s, write_cpu) = analyze_split(
            path, BENCH_DIR / f"split-{path.suffix[1:]}")
        out = BENCH_DIR / f"analyze-{path.suffix[1:]}"
        analyze_s, analyze_cpu, peak_mb, status = child([wingbeat, "analyze", str(path), "-o", str(out)])
        if status != 0:
            raise RuntimeError(f"wingbeat analyze {path} failed with status {status}")
        csv_s, parquet_s = write_seconds(out)
        rows[path.suffix] = {"size_mb": size_mb, "messages": n_ref, "decoded": n_ours, "pymavlink_s": ref_s,
                             "pymavlink_cpu_s": ref_cpu, "columnar_s": ours_s, "read_log_s": log_s,
                             "estimate_s": estimate_s, "write_s": write_s, "analyze_s": analyze_s,
                             "read_log_cpu_s": log_cpu, "estimate_cpu_s": estimate_cpu, "write_cpu_s": write_cpu,
                             "analyze_cpu_s": analyze_cpu, "peak_mb": peak_mb, "csv_s": csv_s, "parquet_s": parquet_s}
    data = shared_data()
    ulog = None if data is None else data / "logs" / "px4-quad-realflight-cubeorange-hop.ulg"
    if ulog is not None and ulog.is_file():
        from pyulog import ULog

        start = time.perf_counter()
        ULog(str(ulog))
        pyulog_s = time.perf_counter() - start
        rows[".ulg"] = {"size_mb": ulog.stat().st_size / 1e6, "pyulog_s": pyulog_s,
                        "read_log_s": read_log_seconds(ulog)}

    print(f"one-hour 200 Hz flight; interpreter + imports alone: {baseline_s:.1f} s, {baseline_mb:.0f} MB resident; "
          f"load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end")
    print(f"{'file':6s} {'MB':>6s} {'messages':>9s} {'pymavlink s':>11s} {'columnar s':>10s} {'read_log s':>10s} "
          f"{'analyze s':>9s} {'analyze/pymavlink':>17s} {'peak MB':>8s} {'peak/file':>9s} "
          f"{'peak-imports/file':>17s}")
    for suffix, r in rows.items():
        if suffix == ".ulg":
            continue
        ratio = r["analyze_s"] / r["pymavlink_s"]
        verdict = "moonshot" if ratio <= MOONSHOT_RATIO else "goal" if ratio <= GOAL_RATIO else "MISSED"
        print(f"{suffix:6s} {r['size_mb']:6.1f} {r['messages']:9d} {r['pymavlink_s']:11.1f} {r['columnar_s']:10.2f} "
              f"{r['read_log_s']:10.2f} {r['analyze_s']:9.1f} {ratio:12.3f} {verdict:>4s} {r['peak_mb']:8.0f} "
              f"{r['peak_mb'] / r['size_mb']:9.2f} {(r['peak_mb'] - baseline_mb) / r['size_mb']:17.2f}")
        print(f"{'':6s} CPU time (user + system, every thread): pymavlink {r['pymavlink_cpu_s']:.1f} s, analyze "
              f"{r['analyze_cpu_s']:.1f} s: {r['analyze_cpu_s'] / r['pymavlink_cpu_s']:.3f}x (what a loaded machine "
              "changes least)")
        print(f"{'':6s} its steps run here in turn (s, CPU s): start-up and imports {baseline_s:.1f} "
              f"({baseline_cpu:.1f}), read {r['read_log_s']:.1f} ({r['read_log_cpu_s']:.1f}), estimate "
              f"{r['estimate_s']:.1f} ({r['estimate_cpu_s']:.1f}), write {r['write_s']:.1f} ({r['write_cpu_s']:.1f}) "
              f"(states.csv alone {r['csv_s']:.1f} s, in a thread beside the others; "
              f"states.parquet alone {r['parquet_s']:.1f} s)")
    if ".ulg" in rows:
        r = rows[".ulg"]
        print(f"{'.ulg':6s} {r['size_mb']:6.1f} (shared PX4 log) pyulog {r['pyulog_s']:.2f} s, "
              f"read_log {r['read_log_s']:.2f} s")
    print(f"goals: analyze <= {GOAL_RATIO:g} x pymavlink's read (moonshot {MOONSHOT_RATIO:g}); "
          f"peak memory <= {MEMORY_GOAL:g} x the file")
    return {"baseline_mb": baseline_mb, **rows}


if __name__ == "__main__":
    run()
