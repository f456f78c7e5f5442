"""The vehicle link: the ONLY package that imports pymavlink (DESIGN.md).

* ``spec.py`` - validated link URLs (``udpin:0.0.0.0:14550``, ``tcp:127.0.0.1:5760``, serial) and opening them.
* ``decode.py`` - MAVLink / DataFlash / ULog messages -> typed SI samples (units are converted there, once).
* ``logs.py`` - ``read_log(path)``: a whole .tlog / .bin / .ulg (or .gz of one) -> :class:`FlightLog`.

MAVLink 2 and the ``all`` dialect (ardupilotmega plus development: AVAILABLE_MODES, CURRENT_MODE; see
docs/decisions.md) are selected here, before any module of the package imports pymavlink (pymavlink reads
``MAVLINK20`` and ``MAVLINK_DIALECT`` once, at its first import).
"""

from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ["MAVLINK_DIALECT"] = "all"  # a superset of ardupilotmega: the station needs its messages
