"""A seeded stream of hostile datagrams for the vehicle's GCS port: random bytes, bit-flipped and truncated
copies of valid frames, oversized datagrams, MAVLink 1 and 2 frames, commands addressed to other systems, and
every message of the dialect with random fields addressed to another system.  None of it may change the
vehicle: what is addressed to it is corrupt, and what is well formed is addressed elsewhere.

``datagrams(seed, vehicle_sysid)`` yields ``(kind, bytes)`` for ever; the same seed gives the same stream.
"""

from __future__ import annotations

import os
import random
from collections.abc import Iterator

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

M = mavutil.mavlink
KINDS = ("random", "bitflip", "truncated", "oversized", "mavlink1", "wrong_sysid", "any_message")
STRUCT_CHAR = {"float": "f", "double": "d", "int8_t": "b", "uint8_t": "B", "int16_t": "h", "uint16_t": "H",
               "int32_t": "i", "uint32_t": "I", "int64_t": "q", "uint64_t": "Q", "char": "s",
               "uint8_t_mavlink_version": "B"}          # pymavlink field type -> struct format character
_HI = {"b": 127, "B": 255, "h": 2**15 - 1, "H": 2**16 - 1, "i": 2**31 - 1, "I": 2**32 - 1, "q": 2**63 - 1,
       "Q": 2**64 - 1}
MESSAGE_CLASSES = sorted(M.mavlink_map.values(), key=lambda c: c.id)     # every message of the dialect


def int_range(ch: str) -> tuple[int, int]:
    """(lowest, highest) value of the integer struct format character ``ch``."""
    hi = _HI[ch]
    return (-hi - 1 if ch in "bhiq" else 0), hi


def fields(cls) -> list[tuple[str, str, int]]:
    """(name, type, array length) in the constructor's order (``fieldnames``; pymavlink keeps the array
    lengths in wire order, ``ordered_fieldnames``)."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(name, typ, lengths[name]) for name, typ in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def _value(rng: random.Random, ch: str, n: int):
    if ch in "fd":
        return rng.choice([0.0, 1.0, -1.0, float("nan"), float("inf"), rng.uniform(-1e9, 1e9)])
    if ch == "s":
        return bytes(rng.randrange(256) for _ in range(max(1, n)))
    lo, hi = int_range(ch)
    return rng.choice([lo, hi, 0, 1, rng.randint(lo, hi)])


def _random_message(rng: random.Random, mav, not_sysid: int) -> bytes | None:
    cls = rng.choice(MESSAGE_CLASSES)
    if "target_system" not in cls.fieldnames:
        return None          # a broadcast message of random content could be a real one: keep to addressed
    vals = []
    for name, typ, n in fields(cls):
        ch = STRUCT_CHAR[typ]
        if name == "target_system":
            vals.append(rng.choice([v for v in (0, 2, 42, 200, 254) if v not in (not_sysid, 0)]))
        elif n and typ != "char":
            vals.append([_value(rng, ch, 1) for _ in range(n)])
        else:
            vals.append(_value(rng, ch, n))
    try:
        return cls(*vals).pack(mav)
    except Exception:
        return None


def datagrams(seed: int, vehicle_sysid: int) -> Iterator[tuple[str, bytes]]:
    rng = random.Random(seed)
    mav = M.MAVLink(None, srcSystem=66, srcComponent=190)
    mine = [                                           # valid frames addressed to the vehicle: only ever corrupted
        M.MAVLink_command_long_message(vehicle_sysid, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0,
                                       0, 0).pack(mav),
        M.MAVLink_command_long_message(vehicle_sysid, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0).pack(mav),
        M.MAVLink_param_set_message(vehicle_sysid, 1, b"WPNAV_SPEED", 0.5, M.MAV_PARAM_TYPE_REAL32).pack(mav),
        M.MAVLink_mission_clear_all_message(vehicle_sysid, 1, 0).pack(mav),
    ]
    while True:
        kind = rng.choice(KINDS)
        if kind == "random":
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 300)))
        elif kind == "bitflip":
            buf = bytearray(rng.choice(mine))
            # 1-3 DISTINCT bits (the same bit twice would give the valid frame back), never the magic:
            # exercise the CRC, not the resync
            for bit in rng.sample(range(8, 8 * len(buf)), rng.randint(1, 3)):
                buf[bit // 8] ^= 1 << (bit % 8)
            data = bytes(buf)
        elif kind == "truncated":
            f = rng.choice(mine)
            data = f[:rng.randrange(1, len(f) - 1)]
        elif kind == "oversized":
            n = rng.choice([4097, 9000, 30000, 65000])
            data = (rng.choice(mine)[:-3] + bytes(rng.randrange(256) for _ in range(64))) * (n // 70 + 1)
            data = data[:n]
        elif kind == "mavlink1":
            cmd = M.MAVLink_command_long_message(rng.choice([2, 42, 200]), 1, M.MAV_CMD_COMPONENT_ARM_DISARM,
                                                 0, 0, 21196, 0, 0, 0, 0, 0)
            data = cmd.pack(mav, force_mavlink1=True)
        elif kind == "wrong_sysid":
            other = rng.choice([v for v in (2, 42, 200, 254) if v != vehicle_sysid])
            data = rng.choice([
                M.MAVLink_command_long_message(other, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0,
                                               0, 0),
                M.MAVLink_set_mode_message(other, 1, 9),
                M.MAVLink_param_set_message(other, 1, b"WPNAV_SPEED", 0.5, M.MAV_PARAM_TYPE_REAL32),
                M.MAVLink_mission_count_message(other, 1, 3, 0),
            ]).pack(mav)
        else:
            data = _random_message(rng, mav, vehicle_sysid)
            if data is None:
                continue
        yield kind, data
