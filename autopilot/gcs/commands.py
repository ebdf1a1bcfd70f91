"""The command protocol: COMMAND_LONG / COMMAND_INT (and the SET_MODE message) -> navigator calls -> one ACK.

Mode encodings (DO_SET_MODE p1 base mode, p2 custom mode, p3 custom sub mode), the rule used here:

* p1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1); a base mode without it is DENIED (we have no
  standard-mode mapping);
* **p3 == 0 (or NaN): p2 is an ArduCopter custom-mode number**, the vehicle's own :class:`Mode` numbering
  (MAVProxy, pymavlink ``set_mode``, which send p3 = 0): 3 AUTO, 4 GUIDED, 5 LOITER, 6 RTL, 9 LAND,
  17 BRAKE (0 STABILIZE is passed to the navigator, which refuses it);
* **p3 != 0: PX4 main/sub mode** (MAVSDK): only main mode 4 AUTO has sub modes; 2 TAKEOFF (a takeoff to
  TKOFF_ALT), 3 LOITER, 4 MISSION (AUTO), 5 RTL, 6 LAND.  Other PX4 main/sub pairs are DENIED.
  PX4 main modes sent without a sub mode (POSCTL 3, OFFBOARD 6, ...) cannot be told from ArduCopter
  numbers and are read as ArduCopter numbers (3 = AUTO, 6 = RTL): this is the documented limit of the rule.
* SET_MODE message: ``custom_mode`` > 0xFFFF is PX4's packed form (main << 16 | sub << 24), otherwise an
  ArduCopter number.

Location arguments: COMMAND_LONG p5/p6 are latitude/longitude (deg), p7 altitude above home (m); COMMAND_INT
x/y are degE7 with its ``frame`` saying what z is (0/5 above the reference = AMSL, 3/6 above home).  NaN
means "unchanged / default" everywhere; DO_REPOSITION with NaN/0 lat-lon keeps the current horizontal
position.  Results are MAV_RESULT codes; reasons go back as STATUSTEXT (by the endpoint).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

from ..geodesy import Home
from ..vehicle_api import Mode, Result, VehicleCommands
from .mavio import mavlink

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
FORCE_MAGIC = 21196
PX4_AUTO = 4
PX4_AUTO_SUB = {3: Mode.LOITER, 4: Mode.AUTO, 5: Mode.RTL, 6: Mode.LAND}
PX4_SUB_TAKEOFF = 2
GLOBAL_AMSL_FRAMES = (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT)
GLOBAL_REL_FRAMES = (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


# MAV_CMD_INJECT_FAILURE: the (FAILURE_UNIT, FAILURE_TYPE) pairs the simulator models (sitl.faults.MAVLINK_MAP,
# a test checks the two agree: the autopilot does not import the simulator); FAILURE_TYPE_OK (0) on any of these
# units clears its faults
FAULT_PARAM = "SIM_FAULT_EN"
SIMULATED_FAILURES = frozenset({(0, 1), (0, 2), (0, 3), (0, 4), (0, 7), (1, 1), (1, 4), (1, 7), (5, 1), (5, 2),
                                (6, 1), (6, 2), (7, 1), (7, 2), (7, 3), (7, 4), (101, 5), (102, 2), (102, 5)})
FAILURE_UNITS = frozenset(u for u, _ in SIMULATED_FAILURES)


class Cmd(NamedTuple):
    """A command from either message, normalised: lat/lon in deg (NaN if absent), alt as ``frame`` says."""

    command: int
    p1: float
    p2: float
    p3: float
    p4: float
    lat: float
    lon: float
    alt: float
    frame: int
    confirmation: int


def from_command_long(m: Any) -> Cmd:
    return Cmd(m.command, m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7,
               mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, m.confirmation)


def from_command_int(m: Any) -> Cmd:
    lat = m.x / 1e7 if m.x not in (0, 0x7FFFFFFF) else math.nan
    lon = m.y / 1e7 if m.y not in (0, 0x7FFFFFFF) else math.nan
    return Cmd(m.command, m.param1, m.param2, m.param3, m.param4, lat, lon, m.z, m.frame, 0)


class ModeRequest(NamedTuple):
    mode: Mode | None = None
    takeoff: bool = False
    error: str = ""


def decode_do_set_mode(p1: float, p2: float, p3: float) -> ModeRequest:
    """DO_SET_MODE parameters -> what to do (rule in the module docstring)."""
    if not math.isfinite(p1) or not int(p1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return ModeRequest(error=f"DO_SET_MODE: base mode {p1:g} lacks CUSTOM_MODE_ENABLED")
    if not math.isfinite(p2):
        return ModeRequest(error="DO_SET_MODE: no custom mode")
    main = int(p2)
    sub = int(p3) if math.isfinite(p3) else 0
    if sub != 0:
        return _px4(main, sub)
    return _ardu(main)


def decode_set_mode_message(base_mode: int, custom_mode: int) -> ModeRequest:
    if not base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return ModeRequest(error=f"SET_MODE: base mode {base_mode} lacks CUSTOM_MODE_ENABLED")
    if custom_mode > 0xFFFF:
        return _px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
    return _ardu(custom_mode)


def _ardu(number: int) -> ModeRequest:
    try:
        return ModeRequest(Mode(number))
    except ValueError:
        known = ", ".join(f"{m.value} {m.name}" for m in Mode)
        return ModeRequest(error=f"unknown mode {number} (modes: {known})")


def _px4(main: int, sub: int) -> ModeRequest:
    if main == PX4_AUTO and sub == PX4_SUB_TAKEOFF:
        return ModeRequest(takeoff=True)
    if main == PX4_AUTO and sub in PX4_AUTO_SUB:
        return ModeRequest(PX4_AUTO_SUB[sub])
    return ModeRequest(error=f"PX4 mode main {main} sub {sub} not supported (AUTO: TAKEOFF, LOITER, "
                             f"MISSION, RTL, LAND)")


class TelemetryPort(Protocol):
    def request(self, msg_id: int, p2: float = math.nan) -> bool: ...       # send once now
    def set_interval(self, msg_id: int, interval_us: float) -> bool: ...
    def interval_us(self, msg_id: int) -> int | None: ...


def _nan(x: float) -> bool:
    return not math.isfinite(x)


class CommandHandler:
    """Executes one normalised :class:`Cmd`; returns the ACK's Result."""

    def __init__(self, nav: VehicleCommands, home: Callable[[], Home], telemetry: TelemetryPort,
                 takeoff_alt: Callable[[], float], params: Any = None):
        self.nav = nav
        self.home = home
        self.telemetry = telemetry
        self.takeoff_alt = takeoff_alt
        self.params = params            # the ParamStore, for MAV_CMD_PREFLIGHT_STORAGE
        c = mavlink
        self.table: dict[int, Callable[[Cmd], Result]] = {
            c.MAV_CMD_COMPONENT_ARM_DISARM: self._arm,
            c.MAV_CMD_NAV_TAKEOFF: self._takeoff,
            c.MAV_CMD_NAV_LAND: lambda cmd: self.nav.land(),
            c.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda cmd: self.nav.return_to_launch(),
            c.MAV_CMD_DO_SET_MODE: self._set_mode,
            c.MAV_CMD_MISSION_START: self._mission_start,
            c.MAV_CMD_DO_SET_MISSION_CURRENT: self._set_current,
            c.MAV_CMD_DO_CHANGE_SPEED: self._change_speed,
            c.MAV_CMD_DO_REPOSITION: self._reposition,
            c.MAV_CMD_GET_HOME_POSITION: self._get_home,
            c.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            c.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_interval,
            c.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_interval,
            c.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            c.MAV_CMD_PREFLIGHT_STORAGE: self._storage,
            c.MAV_CMD_INJECT_FAILURE: self._inject_failure,
        }

    def execute(self, cmd: Cmd) -> Result:
        fn = self.table.get(cmd.command)
        if fn is None:
            return Result(UNSUPPORTED, f"command {cmd.command} not supported")
        return fn(cmd)

    def apply_mode(self, req: ModeRequest) -> Result:
        if req.error:
            return Result(DENIED, req.error)
        if req.takeoff:
            return self.nav.takeoff(self.takeoff_alt())
        return self.nav.set_mode(req.mode)

    # ---- handlers ------------------------------------------------------------------------------------
    def _arm(self, cmd: Cmd) -> Result:
        force = cmd.p2 == FORCE_MAGIC
        if cmd.p1 == 1.0:
            return self.nav.arm(force=force)
        if cmd.p1 == 0.0:
            return self.nav.disarm(force=force)
        return Result(DENIED, f"ARM_DISARM: param1 must be 1 (arm) or 0 (disarm), got {cmd.p1:g}")

    def _alt_above_home(self, cmd: Cmd) -> float | None:
        """Height above home from the command's altitude and frame (None: frame not supported)."""
        if cmd.frame in GLOBAL_AMSL_FRAMES:
            return cmd.alt - self.home().alt_m
        if cmd.frame in GLOBAL_REL_FRAMES:
            return cmd.alt
        return None

    def _takeoff(self, cmd: Cmd) -> Result:
        if _nan(cmd.alt):
            return self.nav.takeoff(self.takeoff_alt())
        h = self._alt_above_home(cmd)
        if h is None:
            return Result(DENIED, f"NAV_TAKEOFF: frame {cmd.frame} not supported")
        if h <= 0.0:
            return Result(DENIED, f"NAV_TAKEOFF: altitude {h:g} m above home must be positive")
        return self.nav.takeoff(h)

    def _set_mode(self, cmd: Cmd) -> Result:
        return self.apply_mode(decode_do_set_mode(cmd.p1, cmd.p2, cmd.p3))

    def _mission_start(self, cmd: Cmd) -> Result:
        first = 0 if _nan(cmd.p1) else int(cmd.p1)
        last = -1 if _nan(cmd.p2) or cmd.p2 <= 0 else int(cmd.p2)
        if first < 0:
            return Result(DENIED, f"MISSION_START: first item {first} < 0")
        return self.nav.start_mission(first, last)

    def _set_current(self, cmd: Cmd) -> Result:
        if _nan(cmd.p1) or cmd.p1 < 0:
            return Result(DENIED, f"DO_SET_MISSION_CURRENT: bad item {cmd.p1:g}")
        return self.nav.set_current(int(cmd.p1))

    def _change_speed(self, cmd: Cmd) -> Result:
        if _nan(cmd.p2) or cmd.p2 < 0:        # -1 / NaN: no change
            return Result(ACCEPTED)
        if cmd.p2 == 0.0:
            return Result(DENIED, "DO_CHANGE_SPEED: speed 0 (use a hold mode to stop)")
        return self.nav.change_speed(float(cmd.p2))

    def _reposition(self, cmd: Cmd) -> Result:
        """NaN lat/lon or altitude: that part unchanged, passed on as NaN for the navigator to fill from what it
        flies (the goto or takeoff under way, else its reference) -- not from the estimate, which would turn
        an altitude-less goto during a takeoff into a ground-height target."""
        n = e = d = math.nan
        home = self.home()
        if not (_nan(cmd.lat) or _nan(cmd.lon)):
            if not (-90.0 <= cmd.lat <= 90.0 and -180.0 <= cmd.lon <= 180.0):
                return Result(DENIED, f"DO_REPOSITION: lat/lon {cmd.lat:g}, {cmd.lon:g} out of range")
            n, e, _ = home.to_ned(cmd.lat, cmd.lon, home.alt_m)
        if not _nan(cmd.alt):
            h = self._alt_above_home(cmd)
            if h is None:
                return Result(DENIED, f"DO_REPOSITION: frame {cmd.frame} not supported")
            d = -h
        yaw = None if _nan(cmd.p4) else math.radians(cmd.p4)
        if not _nan(cmd.p1) and cmd.p1 > 0:
            r = self.nav.change_speed(float(cmd.p1))
            if r.code != ACCEPTED:
                return r
        return self.nav.reposition((n, e, d), yaw)

    def guided_item(self, item: Any) -> Result:
        """A MISSION_ITEM with ``current`` 2 (goto its position) or 3 (change altitude only), as a reposition."""
        if item.command != mavlink.MAV_CMD_NAV_WAYPOINT:
            return Result(UNSUPPORTED, f"guided item: command {item.command} (only NAV_WAYPOINT 16)")
        if item.current == 3:
            lat = lon = math.nan
        else:
            lat, lon = item.x / 1e7, item.y / 1e7
        return self._reposition(Cmd(mavlink.MAV_CMD_DO_REPOSITION, math.nan, 0.0, 0.0, math.nan, lat, lon,
                                    float(item.z), int(item.frame), 0))

    def _get_home(self, cmd: Cmd) -> Result:
        self.telemetry.request(mavlink.MAVLINK_MSG_ID_HOME_POSITION)
        return Result(ACCEPTED)

    def _capabilities(self, cmd: Cmd) -> Result:
        if not _nan(cmd.p1) and cmd.p1 != 1.0:
            return Result(ACCEPTED)          # p1 = 0: "do not send"
        self.telemetry.request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        return Result(ACCEPTED)

    def _storage(self, cmd: Cmd) -> Result:
        """PREFLIGHT_STORAGE p1: 1 write every parameter to the store's file now, 0 read them back from it (all
        or nothing); 2 (reset to defaults) is not supported.  p2 (mission storage) and the rest are ignored:
        accepted missions are written at once by the autopilot process (``autopilot.persist``), as accepted
        PARAM_SETs are (as ArduPilot does)."""
        from ..params import ParamFileError

        store = self.params
        if _nan(cmd.p1):
            return Result(DENIED, "PREFLIGHT_STORAGE: no parameter action (0 read, 1 write)")
        action = int(cmd.p1)
        if action not in (0, 1):
            return Result(UNSUPPORTED, f"PREFLIGHT_STORAGE: parameter action {cmd.p1:g} not supported "
                                       "(0 read, 1 write)")
        if store is None or getattr(store, "path", None) is None:
            return Result(FAILED, "PREFLIGHT_STORAGE: no parameter file (autopilot --params FILE or --log DIR)")
        if action == 1:
            try:
                store.save(store.path)
            except OSError as exc:
                return Result(FAILED, f"parameters not saved: {exc.strerror or exc}")
            return Result(ACCEPTED)
        try:
            store.load(store.path)
        except ParamFileError as exc:
            return Result(FAILED, f"parameters not read (kept): {exc}")
        return Result(ACCEPTED)

    def _inject_failure(self, cmd: Cmd) -> Result:
        """MAV_CMD_INJECT_FAILURE (p1 FAILURE_UNIT, p2 FAILURE_TYPE, p3 instance), refused unless SIM_FAULT_EN is
        1; queued for the simulator on the flight core (``core.fault_requests``), which applies it from the
        control tick after next (``sitl.faults``)."""
        store = self.params
        if store is None or FAULT_PARAM not in store or store.get(FAULT_PARAM) < 0.5:
            return Result(DENIED, f"INJECT_FAILURE: failure injection is off ({FAULT_PARAM} 0)")
        if _nan(cmd.p1) or _nan(cmd.p2):
            return Result(DENIED, "INJECT_FAILURE: no failure unit or type")
        unit, ftype = int(cmd.p1), int(cmd.p2)
        inst = 0 if _nan(cmd.p3) else int(cmd.p3)
        if (unit, ftype) not in SIMULATED_FAILURES and not (ftype == 0 and unit in FAILURE_UNITS):
            return Result(UNSUPPORTED, f"INJECT_FAILURE: unit {unit} type {ftype} is not simulated")
        requests = getattr(getattr(self.nav, "core", None), "fault_requests", None)
        if requests is None:
            return Result(FAILED, "INJECT_FAILURE: no simulator behind this vehicle")
        requests.append((unit, ftype, inst))
        return Result(ACCEPTED)

    def _request_message(self, cmd: Cmd) -> Result:
        if _nan(cmd.p1):
            return Result(DENIED, "REQUEST_MESSAGE: no message id")
        if not self.telemetry.request(int(cmd.p1), cmd.p2):
            return Result(UNSUPPORTED, f"REQUEST_MESSAGE: message {int(cmd.p1)} not available")
        return Result(ACCEPTED)

    def _set_interval(self, cmd: Cmd) -> Result:
        if _nan(cmd.p1):
            return Result(DENIED, "SET_MESSAGE_INTERVAL: no message id")
        if _nan(cmd.p2):
            return Result(DENIED, "SET_MESSAGE_INTERVAL: no interval")
        if not self.telemetry.set_interval(int(cmd.p1), cmd.p2):
            return Result(UNSUPPORTED, f"SET_MESSAGE_INTERVAL: message {int(cmd.p1)} is not streamed")
        return Result(ACCEPTED)

    def _get_interval(self, cmd: Cmd) -> Result:
        if _nan(cmd.p1) or self.telemetry.interval_us(int(cmd.p1)) is None:
            return Result(UNSUPPORTED, f"GET_MESSAGE_INTERVAL: message {cmd.p1:g} is not streamed")
        return Result(ACCEPTED)
