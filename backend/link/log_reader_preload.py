"""Imported once by the forkserver of the log reader children (:data:`backend.link.log_process.PRELOAD`):
besides the readers themselves, it loads the columnar readers' compiled framing code (numba's on-disk cache)
there, so that every child forked to read a log starts with it loaded (about 1.5 s per child otherwise on
the 2-core development machine), and pyulog, which :mod:`backend.link.logs` imports only to read a .ulg."""

from __future__ import annotations

import numpy as np
import pyulog  # (logs imports it only when a .ulg is read: loaded here once, not in every child that reads one)

from backend.link import dataflash_columns, logs, tlog_columns

WARM_BYTES = 64  # bytes of zeros framed once (no message in them)


def warm_readers() -> None:
    """Frame a few zero bytes as a .tlog and as a DataFlash log, typed as the readers' read-only memory maps."""
    zeros = np.zeros(WARM_BYTES, dtype=np.uint8)
    zeros.setflags(write=False)
    tlog_columns.frame_tlog(zeros)
    dataflash_columns.index_dataflash(zeros)


warm_readers()

__all__ = ["logs", "pyulog", "warm_readers"]
