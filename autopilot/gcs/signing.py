"""MAVLink 2 message signing on the ground-station link: who may talk to the vehicle.

With a key (``--signing-key FILE``: the 32-byte secret as 64 hexadecimal characters, or MAV SETUP_SIGNING),
every message the vehicle sends is signed and every message it receives must carry a valid signature whose
timestamp is newer than the last one of its stream (link id, system, component); a new stream is accepted when
its timestamp is at most one minute behind the vehicle's own (the MAVLink signing spec).  Refused, and
counted by cause: ``unsigned`` (no signature; only RADIO_STATUS may come unsigned, as the spec allows),
``forged`` (a signature that does not verify with the key) and ``replayed`` (a valid signature with a stale
timestamp).  The endpoint announces each cause once by STATUSTEXT.  The key is never logged, announced or sent.

Why our own verification and not pymavlink's ``check_signature``: pymavlink records a stream's timestamp
*before* it checks the signature, so one forged frame with a timestamp far in the future makes every later
genuine frame of that stream "old" and refused (a one-packet denial of service); here a stream's timestamp
moves only on a verified frame.

Timestamps are signing time, the one clock here that is wall time by definition: units of 10 us since
2015-01-01 00:00:00 UTC (``epoch_clock`` is injectable for tests).  Outgoing frames carry
``max(last + 1, now)`` so peers that joined late accept the vehicle's stream.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

SIGNING_EPOCH_S = 1420070400                # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000                       # 10 us units
NEW_STREAM_WINDOW = 60 * TICKS_PER_S        # a new stream may be at most a minute behind
SIGNATURE_LEN = 13                          # link id (1), timestamp (6), signature (6)
IFLAG_SIGNED = 0x01
UNSIGNED_OK = frozenset((109, 166))         # RADIO_STATUS, RADIO (the spec's example of unsigned-allowed)
CAUSES = ("unsigned", "forged", "replayed")


class SigningKeyError(ValueError):
    """A key file that cannot be used (missing, unreadable, not 64 hexadecimal characters)."""


def read_key_file(path: str | Path) -> bytes:
    """The 32-byte secret from FILE (64 hex characters; surrounding whitespace ignored)."""
    try:
        text = Path(path).read_text(encoding="ascii", errors="strict").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key {path}: cannot read it ({getattr(exc, 'strerror', None) or exc})") \
            from None
    if len(text) != 64:
        raise SigningKeyError(f"signing key {path}: expected 64 hexadecimal characters (32 bytes), got "
                              f"{len(text)} characters")
    try:
        return bytes.fromhex(text)
    except ValueError:
        raise SigningKeyError(f"signing key {path}: not hexadecimal") from None


def write_key_file(path: str | Path, key: bytes) -> None:
    """Replace FILE with ``key`` (hex), readable by the owner only, atomically (old or new, never half)."""
    from ..persist import write_atomic

    write_atomic(path, (key.hex() + "\n").encode("ascii"), backup=False, mode=0o600)


def signing_time(epoch_s: float) -> int:
    return max(0, int((epoch_s - SIGNING_EPOCH_S) * TICKS_PER_S))


class Signing:
    """The vehicle's signing state.  ``key`` None: signing off (everything accepted, nothing signed)."""

    def __init__(self, key: bytes | None = None, epoch_clock: Callable[[], float] = time.time,
                 key_file: str | Path | None = None):
        if key is not None and len(key) != 32:
            raise SigningKeyError("signing key must be 32 bytes")
        self.key = key if key and any(key) else None
        self.epoch_clock = epoch_clock
        self.key_file = key_file
        self.streams: dict[tuple[int, int, int], int] = {}
        self.counts = dict.fromkeys(CAUSES, 0)
        self.accepted = 0

    @property
    def enabled(self) -> bool:
        return self.key is not None

    def now(self) -> int:
        return signing_time(self.epoch_clock())

    def set_key(self, key: bytes, initial_timestamp: int = 0) -> None:
        """SETUP_SIGNING: a new key (all zero: signing off); kept in the key file when there is one."""
        self.key = bytes(key) if any(key) else None
        self.streams.clear()
        if self.key_file is not None:
            write_key_file(self.key_file, bytes(key))

    def verify(self, msg: Any) -> str:
        """'' when ``msg`` (a decoded pymavlink message with its frame) may be used, else the cause."""
        if self.key is None:
            return ""
        buf = bytes(msg.get_msgbuf())
        signed = len(buf) > 10 + SIGNATURE_LEN and buf[0] == 0xFD and buf[2] & IFLAG_SIGNED
        if not signed:
            if msg.get_msgId() in UNSIGNED_OK:
                return ""
            self.counts["unsigned"] += 1
            return "unsigned"
        link_id = buf[-13]
        tlow, thigh = struct.unpack("<IH", buf[-12:-6])
        ts = tlow | (thigh << 32)
        want = hashlib.sha256(self.key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(want, buf[-6:]):
            self.counts["forged"] += 1
            return "forged"
        stream = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(stream)
        if (last is not None and ts <= last) or (last is None and ts + NEW_STREAM_WINDOW < self.now()):
            self.counts["replayed"] += 1
            return "replayed"
        self.streams[stream] = ts
        self.accepted += 1
        return ""

    def prepare_outgoing(self, mav: Any) -> None:
        """Make pymavlink's encoder ``mav`` sign with the key (or stop signing), its timestamp not behind now."""
        sg = mav.signing
        if self.key is None:
            sg.secret_key, sg.sign_outgoing = None, False
            return
        sg.secret_key, sg.sign_outgoing = self.key, True
        sg.timestamp = max(sg.timestamp, self.now())
