"""MAVLink 2 signing, the same way on the station's link and on the simulated vehicle.

The 32-byte secret key is written as 64 hex digits or given as a passphrase whose SHA-256 digest is the
key (MAVProxy's ``signing setup PASSPHRASE``, so a key set up there works here). With a key, every packet
sent is signed and every one received must carry a valid signature (pymavlink checks it: a bad one, a
replayed timestamp or an unsigned packet is rejected as BAD_DATA and counted in pymavlink's
``badsig_count`` / ``reject_count``); the only unsigned message accepted is RADIO_STATUS, which SiK-type
radios inject unsigned.
"""

from __future__ import annotations

import hashlib
import re
from typing import Any

from backend.link.spec import mavlink

KEY_BYTES = 32
_HEX_KEY = re.compile(r"^[0-9a-fA-F]{64}$")


def signing_key(text: str) -> bytes:
    """The secret key of ``text``: 64 hex digits as they are, anything else as a passphrase (SHA-256)."""
    if not text:
        raise ValueError("a signing key or passphrase must not be empty")
    return bytes.fromhex(text) if _HEX_KEY.match(text) else hashlib.sha256(text.encode()).digest()


def _radio_status_only(_mav: Any, msg_id: int) -> bool:
    return msg_id == mavlink.MAVLINK_MSG_ID_RADIO_STATUS


def sign_link(conn: Any, key: bytes) -> None:
    """Sign what ``conn`` (a pymavlink connection) sends with ``key`` and accept only signed packets."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a MAVLink signing key has {KEY_BYTES} bytes, got {len(key)}")
    conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=_radio_status_only)


def rejected_by_signing(conn: Any) -> int:
    """Packets ``conn`` refused for a bad or missing signature (0 without signing)."""
    signing = conn.mav.signing
    return int(signing.badsig_count + signing.reject_count) if signing.secret_key is not None else 0


__all__ = ["KEY_BYTES", "rejected_by_signing", "sign_link", "signing_key"]
