"""``wingbeat analyze`` of a damaged or bogus log is quiet: no pymavlink "bad header 0x.. at N" line per bad
byte (some 4,500 of them for 5 kB of random bytes before the columnar reader), one error line, and the
damage counted in the summary (metrics.json's note) instead."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from backend.cli import main
from bench import REPO_ROOT
from tests.backend.test_columnar_readers import BINS, corrupt


def test_analyze_of_random_bytes_named_bin_prints_one_error_line(tmp_path: Path) -> None:
    path = tmp_path / "random.bin"
    path.write_bytes(np.random.default_rng(11).bytes(5000))
    proc = subprocess.run([sys.executable, "-m", "backend.cli", "analyze", str(path), "-o", str(tmp_path / "out")],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.replace("\r", "\n").splitlines()
    errors = [line for line in lines if line and not line.startswith("reading random.bin")]  # (tqdm's bar)
    assert errors == [f"wingbeat: error: {path}: no DataFlash messages in 5000 bytes (not a log?)"]
    assert "bad header" not in proc.stderr
    assert not (tmp_path / "out").exists()


def test_analyze_of_a_damaged_bin_counts_the_damage_in_the_summary(shared_data: Path, tmp_path: Path,
                                                                   capfd) -> None:
    path = tmp_path / "damaged.bin"
    path.write_bytes(corrupt((shared_data / BINS[2]).read_bytes(), 3))
    capfd.readouterr()
    assert main(["analyze", str(path), "-o", str(tmp_path / "out")]) == 0
    out, err = capfd.readouterr()
    assert "bad header" not in out + err
    lines = err.replace("\r", "\n").splitlines()
    assert [line for line in lines if line and not line.startswith("reading damaged.bin")] == []  # (tqdm's bar)
    note = json.loads((tmp_path / "out" / "metrics.json").read_text())["note"]
    assert "bytes of corrupt data skipped" in note
