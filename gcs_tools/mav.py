"""The ground tools' one MAVLink adapter: a connection to one vehicle, and the command, mission and parameter
protocols as a ground station runs them (MAVLink 2; ``reference/mavlink-clients.md``).

Only this module imports pymavlink in ``gcs_tools``.  Every wait is bounded in wall time (these are network
timeouts); the vehicle's own clock (``time_boot_ms``, simulation time) is read from its messages.
"""

from __future__ import annotations

import math
import os
import re
import struct
import time
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from .missionfile import GLOBAL_FRAMES, Item  # noqa: E402

mav = mavutil.mavlink
GCS_SYSID, GCS_COMPID = 255, 190
_CONNECT_RE = re.compile(r"^(udpin|udpout|udp|tcp|tcpin):([A-Za-z0-9.\-]+):(\d{1,5})$")

MODES = {"STABILIZE": 0, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6, "LAND": 9, "BRAKE": 17}
MODE_NAMES = {v: k for k, v in MODES.items()}
MISSION_RESULTS = {0: "ACCEPTED", 1: "ERROR", 2: "UNSUPPORTED_FRAME", 3: "UNSUPPORTED", 4: "NO_SPACE",
                   5: "INVALID", 6: "INVALID_PARAM1", 7: "INVALID_PARAM2", 8: "INVALID_PARAM3",
                   9: "INVALID_PARAM4", 10: "INVALID_PARAM5_X", 11: "INVALID_PARAM6_Y", 12: "INVALID_PARAM7",
                   13: "INVALID_SEQUENCE", 14: "DENIED", 15: "OPERATION_CANCELLED"}
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
           5: "IN_PROGRESS", 6: "CANCELLED"}


class GcsError(RuntimeError):
    """A protocol exchange failed (timeout, refusal); the message says which and why."""


class ConnectError(ValueError):
    pass


def check_connect(s: str) -> str:
    """Validate a ``--connect`` string: udpin|udpout|udp|tcp|tcpin:HOST:PORT."""
    m = _CONNECT_RE.match(s or "")
    if not m or not 1 <= int(m.group(3)) <= 65535:
        raise ConnectError(f"bad --connect {s!r}: expected udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT "
                           "(e.g. udpin:127.0.0.1:14550)")
    return s


@dataclass
class Ack:
    command: int
    result: int

    @property
    def ok(self) -> bool:
        return self.result == 0

    @property
    def name(self) -> str:
        return RESULTS.get(self.result, str(self.result))


def read_signing_key(path: str) -> bytes:
    """The 32-byte MAVLink 2 signing key from FILE (64 hex characters), or a one-line ConnectError."""
    try:
        text = open(path, encoding="ascii").read().strip()
        key = bytes.fromhex(text)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ConnectError(f"signing key {path}: {getattr(exc, 'strerror', None) or 'not hexadecimal'}") from None
    if len(key) != 32:
        raise ConnectError(f"signing key {path}: expected 64 hexadecimal characters (32 bytes)")
    return key


class Vehicle:
    """One vehicle over one link.  ``connect`` waits for its heartbeat (autopilot component).  With
    ``signing_key`` every message is signed and only correctly signed ones are read."""

    def __init__(self, connect: str, log: str | None = None, signing_key: bytes | None = None):
        check_connect(connect)
        try:
            self.conn = mavutil.mavlink_connection(connect, source_system=GCS_SYSID,
                                                   source_component=GCS_COMPID, autoreconnect=False)
        except OSError as exc:
            raise ConnectError(f"cannot open {connect}: {exc}") from None
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        # a .tlog of what the vehicle sent (MAVExplorer, mavlogdump, mars-gcs plot); written here because
        # pymavlink's UDP connection bypasses its own logfile hook
        self._log = open(log, "wb") if log else None
        self.sysid = 0
        self.compid = 1
        self.last: dict[str, object] = {}     # last message of each type
        self.statustext: list[str] = []
        self.reached: list[tuple[int, float]] = []   # (seq, time_boot_s) from MISSION_ITEM_REACHED
        self.current_seq = -1
        self.time_boot_s = 0.0
        self._hb_wall = 0.0

    # ---- receive
    def _note(self, m) -> None:
        t = m.get_type()
        if m.get_srcSystem() != self.sysid and self.sysid:
            return
        if self._log is not None:
            self._log.write(struct.pack(">Q", int(time.time() * 1e6) & ~3) + m.get_msgbuf())
        self.last[t] = m
        if t == "STATUSTEXT":
            self.statustext.append(m.text)
        elif t == "MISSION_ITEM_REACHED":
            self.reached.append((m.seq, self.time_boot_s))
        elif t == "MISSION_CURRENT":
            self.current_seq = m.seq
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.time_boot_s = tb * 1e-3

    def recv(self, types=None, timeout: float = 1.0, cond=None):
        """The next message of ``types`` (all when None) satisfying ``cond``, or None after ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            if m.get_type() == "BAD_DATA":
                continue
            if self.sysid and m.get_srcSystem() != self.sysid:
                continue
            self._note(m)
            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == self.compid:
                self._hb_wall = time.monotonic()
                if time.monotonic() - getattr(self, "_hb_sent", 0.0) > 1.0:
                    self.heartbeat()
            if (types is None or m.get_type() in types) and (cond is None or cond(m)):
                return m

    def pump(self, duration: float = 0.0) -> None:
        """Read everything waiting (for ``duration`` s at least), keeping ``last`` current."""
        end = time.monotonic() + duration
        while True:
            m = self.conn.recv_match(blocking=duration > 0, timeout=max(0.0, min(0.05, end - time.monotonic())))
            if m is not None:
                if m.get_type() != "BAD_DATA" and (not self.sysid or m.get_srcSystem() == self.sysid):
                    self._note(m)
                    if m.get_type() == "HEARTBEAT":
                        self._hb_wall = time.monotonic()
                continue
            if time.monotonic() >= end:
                break
        if time.monotonic() - getattr(self, "_hb_sent", 0.0) > 1.0:
            self.heartbeat()

    def pump_sim(self, sim_s: float, wall_s: float) -> None:
        """Read until the vehicle's clock (``time_boot_ms``) has advanced ``sim_s`` simulated seconds, or for at
        most ``wall_s`` wall seconds: a wait for the vehicle, not a fixed sleep (at ``--speedup 0`` the
        vehicle's seconds pass many times faster than the wall's)."""
        target = self.time_boot_s + sim_s
        end = time.monotonic() + wall_s
        while self.time_boot_s < target and (left := end - time.monotonic()) > 0:
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.05))
            if m is not None and m.get_type() != "BAD_DATA" and (not self.sysid or m.get_srcSystem() == self.sysid):
                self._note(m)
                if m.get_type() == "HEARTBEAT":
                    self._hb_wall = time.monotonic()
        self.pump()

    def heartbeat(self) -> None:
        self._hb_sent = time.monotonic()
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)

    def connect(self, timeout: float = 15.0) -> Vehicle:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.heartbeat()
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is None or m.get_srcComponent() != 1 or m.type == mav.MAV_TYPE_GCS \
                    or m.autopilot == mav.MAV_AUTOPILOT_INVALID:
                continue
            self.sysid, self.compid = m.get_srcSystem(), m.get_srcComponent()
            self.conn.target_system, self.conn.target_component = self.sysid, self.compid
            self._note(m)
            return self
        raise GcsError(f"no vehicle heartbeat within {timeout:g} s")

    # ---- state
    @property
    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        hb = self.last.get("HEARTBEAT")
        return MODE_NAMES.get(hb.custom_mode, str(hb.custom_mode)) if hb else "?"

    @property
    def landed_state(self) -> int:
        m = self.last.get("EXTENDED_SYS_STATE")
        return m.landed_state if m else 0

    # ---- command protocol
    def command(self, cmd: int, *params: float, timeout: float = 2.0, retries: int = 3) -> Ack:
        p = list(params) + [0.0] * (7 - len(params))
        for conf in range(retries + 1):
            self.conn.mav.command_long_send(self.sysid, self.compid, cmd, conf, *p)
            m = self.recv(("COMMAND_ACK",), timeout, cond=lambda m: m.command == cmd)
            if m is not None:
                if m.result == mav.MAV_RESULT_IN_PROGRESS:
                    m = self.recv(("COMMAND_ACK",), 10 * timeout,
                                  cond=lambda m: m.command == cmd and m.result != mav.MAV_RESULT_IN_PROGRESS)
                    if m is None:
                        break
                return Ack(cmd, m.result)
        raise GcsError(f"no COMMAND_ACK for command {cmd} after {retries + 1} tries")

    def arm(self, arm: bool = True, force: bool = False) -> Ack:
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def arm_when_ready(self, timeout: float = 60.0, retry_s: float = 0.5, retry_sim_s: float = 0.25) -> Ack:
        """Arm, retrying while the vehicle answers TEMPORARILY_REJECTED (its estimator still aligning after
        start-up, say) for up to ``timeout`` wall seconds; any other refusal is final.  The last ACK.  Retries
        every ``retry_sim_s`` of the vehicle's time (at most ``retry_s`` wall s apart): no fixed wall sleep."""
        end = time.monotonic() + timeout
        while True:
            ack = self.arm(True)
            if ack.ok or ack.result != mav.MAV_RESULT_TEMPORARILY_REJECTED or time.monotonic() >= end:
                if not ack.ok:
                    self.pump_sim(0.3, 0.3)     # collect the STATUSTEXT that says why
                return ack
            self.pump_sim(retry_sim_s, retry_s)

    def set_mode(self, name: str) -> Ack:
        name = name.upper()
        if name not in MODES:
            raise ValueError(f"unknown mode {name!r}: one of {', '.join(MODES)}")
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MODES[name], 0.0)

    def home(self, timeout: float = 5.0) -> tuple[float, float, float]:
        """HOME_POSITION (lat, lon deg, alt m), asked for with REQUEST_MESSAGE."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.conn.mav.command_long_send(self.sysid, self.compid, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            m = self.recv(("HOME_POSITION",), 1.0)
            if m is not None:
                return m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3
        raise GcsError(f"no HOME_POSITION within {timeout:g} s")

    # ---- mission protocol
    def _send_item(self, it: Item, mission_type: int) -> None:
        if it.frame in GLOBAL_FRAMES:
            x, y = int(round(it.lat * 1e7)), int(round(it.lon * 1e7))
        else:
            x, y = int(round(it.lat * 1e4)), int(round(it.lon * 1e4))
        self.conn.mav.mission_item_int_send(self.sysid, self.compid, it.seq, it.frame, it.command, it.current,
                                            it.autocontinue, it.param1, it.param2, it.param3, it.param4, x, y,
                                            float(it.alt), mission_type)

    def upload(self, items: list[Item], mission_type: int = 0, timeout: float = 1.5, retries: int = 5) -> None:
        """MISSION_COUNT, then each requested item, until MISSION_ACK; raises GcsError on refusal."""
        n = len(items)
        self.conn.mav.mission_count_send(self.sysid, self.compid, n, mission_type)
        tries = 0
        last_sent = None
        while True:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), timeout,
                          cond=lambda m: getattr(m, "mission_type", 0) == mission_type)
            if m is None:
                tries += 1
                if tries > retries:
                    raise GcsError(f"mission upload timed out ({retries} retries)")
                # the spec: until the first request, the count is resent; after it the vehicle re-requests, and
                # the last item is resent in case its loss is what we are both waiting for
                if last_sent is None:
                    self.conn.mav.mission_count_send(self.sysid, self.compid, n, mission_type)
                else:
                    self._send_item(items[last_sent], mission_type)
                continue
            tries = 0
            if m.get_type() == "MISSION_ACK":
                if m.type != 0:
                    raise GcsError(f"mission refused: {MISSION_RESULTS.get(m.type, m.type)} "
                                   f"({'; '.join(self.statustext[-2:])})")
                return
            if not 0 <= m.seq < n:
                raise GcsError(f"vehicle asked for item {m.seq} of {n}")
            self._send_item(items[m.seq], mission_type)
            last_sent = m.seq

    def download(self, mission_type: int = 0, timeout: float = 0.5, retries: int = 10) -> list[Item]:
        for _ in range(retries + 1):
            self.conn.mav.mission_request_list_send(self.sysid, self.compid, mission_type)
            m = self.recv(("MISSION_COUNT",), timeout)
            if m is not None:
                break
        else:
            raise GcsError("no MISSION_COUNT in answer to MISSION_REQUEST_LIST")
        items = []
        for seq in range(m.count):
            for _ in range(retries + 1):
                self.conn.mav.mission_request_int_send(self.sysid, self.compid, seq, mission_type)
                it = self.recv(("MISSION_ITEM_INT", "MISSION_ITEM"), timeout, cond=lambda i, s=seq: i.seq == s)
                if it is not None:
                    break
            else:
                raise GcsError(f"no MISSION_ITEM_INT {seq}")
            scale = 1e-7 if it.get_type() == "MISSION_ITEM_INT" and it.frame in GLOBAL_FRAMES else (
                1e-4 if it.get_type() == "MISSION_ITEM_INT" else 1.0)
            items.append(Item(seq, it.command, it.frame, it.current, it.autocontinue, it.param1, it.param2,
                              it.param3, it.param4, it.x * scale, it.y * scale, it.z))
        self.conn.mav.mission_ack_send(self.sysid, self.compid, 0, mission_type)
        return items

    def clear(self, mission_type: int = 0, timeout: float = 1.5) -> None:
        for _ in range(3):
            self.conn.mav.mission_clear_all_send(self.sysid, self.compid, mission_type)
            m = self.recv(("MISSION_ACK",), timeout)
            if m is not None:
                if m.type != 0:
                    raise GcsError(f"clear refused: {MISSION_RESULTS.get(m.type, m.type)}")
                return
        raise GcsError("no MISSION_ACK to MISSION_CLEAR_ALL")

    # ---- parameter protocol
    def params(self, timeout: float = 5.0, retries: int = 10) -> dict[str, float]:
        """The whole table: PARAM_REQUEST_LIST, then each index still missing when the stream goes quiet asked
        for alone (PARAM_REQUEST_READ by index, as QGC and MAVProxy do), so a lossy link costs retries, not
        the list."""
        self.conn.mav.param_request_list_send(self.sysid, self.compid)
        got: dict[int, tuple[str, float]] = {}
        count = None
        end = time.monotonic() + timeout
        while time.monotonic() < end and (count is None or len(got) < count):
            m = self.recv(("PARAM_VALUE",), 0.5)
            if m is None:
                if count is not None:
                    break                   # the stream went quiet: ask for the gaps
                self.conn.mav.param_request_list_send(self.sysid, self.compid)     # the request was lost
                continue
            count = m.param_count
            if 0 <= m.param_index < count:
                got[m.param_index] = (m.param_id, m.param_value)
            end = max(end, time.monotonic() + 1.0)
        for _ in range(retries):
            if count is None:
                self.conn.mav.param_request_list_send(self.sysid, self.compid)
                m = self.recv(("PARAM_VALUE",), timeout)
                if m is None:
                    continue
                count = m.param_count
                got[m.param_index] = (m.param_id, m.param_value)
            missing = [i for i in range(count) if i not in got]
            if not missing:
                break
            for i in missing:
                self.conn.mav.param_request_read_send(self.sysid, self.compid, b"", i)
            quiet_end = time.monotonic() + 0.3
            while time.monotonic() < quiet_end and len(got) < count:
                m = self.recv(("PARAM_VALUE",), 0.1)
                if m is not None and 0 <= m.param_index < count:
                    got[m.param_index] = (m.param_id, m.param_value)
                    quiet_end = time.monotonic() + 0.3
        if count is None or len(got) < count:
            raise GcsError(f"parameter list incomplete: {len(got)} of {count}")
        return {name: value for name, value in (got[i] for i in sorted(got))}

    def param_get(self, name: str, timeout: float = 2.0, tries: int = 5) -> float:
        for _ in range(tries):
            self.conn.mav.param_request_read_send(self.sysid, self.compid, name.encode(), -1)
            m = self.recv(("PARAM_VALUE",), timeout, cond=lambda m: m.param_id == name)
            if m is not None:
                return m.param_value
        raise GcsError(f"no PARAM_VALUE for {name}")

    def param_set(self, name: str, value: float, timeout: float = 2.0, tries: int = 5) -> float:
        """Set; returns the value the vehicle reports (unchanged if it refused: GcsError then).  Resent after
        ``timeout`` without the PARAM_VALUE echo, ``tries`` times in all."""
        for _ in range(tries):
            self.conn.mav.param_set_send(self.sysid, self.compid, name.encode(), float(value),
                                         mav.MAV_PARAM_TYPE_REAL32)
            m = self.recv(("PARAM_VALUE",), timeout, cond=lambda m: m.param_id == name)
            if m is not None:
                if not math.isclose(m.param_value, value, rel_tol=1e-6, abs_tol=1e-9):
                    raise GcsError(f"{name} refused: still {m.param_value:g} "
                                   f"({'; '.join(self.statustext[-1:])})")
                return m.param_value
        raise GcsError(f"no PARAM_VALUE echo for {name}")

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None
        self.conn.close()


def read_tlog(path: str):
    """Messages of a MAVLink telemetry log (.tlog, as MAVProxy and ``--log`` write it), in order.

    Raises ``GcsError`` if the file cannot be opened or holds no MAVLink at all."""
    try:
        log = mavutil.mavlink_connection(str(path), notimestamps=False, robust_parsing=True)
    except OSError as exc:
        raise GcsError(f"cannot read {path}: {exc}") from None
    n = 0
    try:
        while True:
            m = log.recv_match()
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                continue
            n += 1
            yield m
    finally:
        log.close()
    if n == 0:
        raise GcsError(f"{path}: no MAVLink messages (not a .tlog?)")
