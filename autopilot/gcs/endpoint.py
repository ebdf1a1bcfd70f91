"""The vehicle's MAVLink ground-station endpoint: one object serviced once per control step.

``GcsEndpoint(nav, params, out="udp:127.0.0.1:14550")`` opens a non-blocking UDP socket on 127.0.0.1 (see
:mod:`autopilot.gcs.mavio` for the addressing, which is ArduPilot/PX4 SITL's), and ``service(t_us)``, called
by the autopilot process every control step with the SIMULATION time, does what is due:

1. receives and handles every waiting datagram (each parsed on its own): commands, mode changes, guided
   setpoints, the mission and parameter protocols, GCS heartbeats;
2. sends the telemetry streams due at this simulation time (:mod:`autopilot.gcs.telemetry`), and a HEARTBEAT
   whenever a wall second has passed without one (a simulation slower than real time, e.g. an overloaded
   machine at ``--speedup 0``, must not look like a lost vehicle to a ground station);
3. publishes the navigator's events (STATUSTEXT, MISSION_CURRENT, MISSION_ITEM_REACHED, HOME_POSITION)
   every ``events_period_us`` of simulation time (10 ms);
4. paces the parameter list and runs the mission protocol's network timeouts.

When nothing is waiting or due it costs a failed ``recvfrom`` and a few comparisons (~5 µs, see
``tests/test_gcs_endpoint.py``).

GCS link loss is judged on the WALL clock (``wall_clock``, default ``time.monotonic``; inject a fake one in
tests): ground stations send their heartbeats at 1 Hz of wall time whatever the simulation speed, so at
``--speedup 0`` (faster than real time) a simulation-time timeout would fire between two perfectly regular
heartbeats; at ``--speedup 1`` both clocks agree.  The link is up from the first HEARTBEAT of type
MAV_TYPE_GCS and lost after GCS_TIMEOUT s (5) of wall time without one; each change is reported once with
``nav.gcs_link(lost)`` (``lost`` True when lost, False when (re)gained) and a STATUSTEXT.  A client that
never sends a GCS heartbeat (a bare pymavlink script) never brings the link up, so it can never be "lost".

Incoming messages must be addressed to us: ``target_system`` 0 or ours, ``target_component`` 0 or ours;
others (another vehicle's commands) are ignored without an ACK.  Every COMMAND_LONG / COMMAND_INT for us
gets exactly one COMMAND_ACK (a reason as STATUSTEXT when not accepted); a retry (``confirmation`` > 0) of
the same command with the same parameters answered in the last 3 s is re-acknowledged with the same result
instead of being run again.

Guided setpoints (SET_POSITION_TARGET_LOCAL_NED in frames LOCAL_NED 1 / LOCAL_OFFSET_NED 7, and
SET_POSITION_TARGET_GLOBAL_INT in frames 0/5 AMSL, 3/6 above home) are passed on in GUIDED only: position
and/or velocity and yaw as the type_mask says; acceleration, force and yaw rate are not used.  Refusals of
these streamed messages are announced at most once a second per reason.

Who may command (``autopilot.gcs.signing`` for the signing rules): with a signing key every received message
must be signed with it (unsigned, forged and replayed ones are dropped, counted in :attr:`refused` and each
cause announced once by STATUSTEXT); with MAV_GCS_SYSID > 0 only that system may command (commands other than
telemetry requests, SET_MODE, setpoints, mission and parameter writes, SETUP_SIGNING): others get DENIED (a
command) or nothing, counted and announced once per system.  SETUP_SIGNING sets or (all-zero key) clears the
key: with signing on it must itself be signed with the current key; with signing off it is taken from any
system allowed to command.  The peer addresses of ground stations that heartbeat or command are protected
in the peer table (``mavio``).

Home: the ``home`` argument, else the navigator's ``home`` attribute when it is a ``geodesy.Home``, else
Jezero (``geodesy.JEZERO_HOME``); a 'home' event with ``status.extra["home"]`` replaces it.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections.abc import Callable
from typing import Any

from ..geodesy import JEZERO_HOME, Home
from ..params import ParamSpec, ParamStore
from ..vehicle_api import MissionItem, Mode, Result, VehicleCommands
from . import telemetry as tm
from .commands import (
    ACCEPTED,
    FAILED,
    GLOBAL_AMSL_FRAMES,
    GLOBAL_REL_FRAMES,
    CommandHandler,
    decode_set_mode_message,
    from_command_int,
    from_command_long,
)
from .mavio import UdpLink, mavlink
from .missionproto import MissionProtocol
from .paramproto import ParamProtocol
from .settings import HEARTBEAT_HZ, STREAM_GROUPS, TAKEOFF_FALLBACK_M, TAKEOFF_PARAM, GcsParams
from .signing import Signing

log = logging.getLogger(__name__)

M = mavlink
RETRY_WINDOW_S = 3.0
HEARTBEAT_WALL_S = 1.0          # never longer than this of wall time between two HEARTBEATs (a slow simulation)
REFUSAL_REPEAT_S = 1.0          # the same refusal of a streamed setpoint is announced at most once a second
STATUSTEXT_LEN = 50
_PARAM_MSGS = frozenset(("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"))
# what "commanding" is (MAV_GCS_SYSID): every message that changes the vehicle ...
_COMMANDING = frozenset(("COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
                         "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT",
                         "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_WRITE_PARTIAL_LIST", "PARAM_SET",
                         "SETUP_SIGNING"))
# ... except commands that only ask for telemetry (a second, monitoring ground station needs them)
_TELEMETRY_COMMANDS = frozenset((M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                 M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_CMD_GET_HOME_POSITION,
                                 M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES))
_SETTINGS_FIELDS = {f: GcsParams.__dataclass_fields__[f] for f in GcsParams.__dataclass_fields__}
SYSID_PARAM = _SETTINGS_FIELDS["sysid"].metadata["mav_name"]



def _readiness(sock):
    """``poll(0)`` of an epoll watching ``sock`` for input (level-triggered), or None where there is no epoll.
    ``service`` runs every control step (500 Hz of simulation time, several kHz of wall time at --speedup 0)
    and the link is idle in almost all of them: asking epoll (~0.7 us) is cheaper than the receive generator's
    recvfrom failing with EAGAIN (~3 us: a system call and an exception)."""
    try:
        ep = select.epoll()
        ep.register(sock.fileno(), select.EPOLLIN)
    except (AttributeError, OSError, ValueError):
        return None
    return ep.poll

class GcsEndpoint:
    def __init__(self, nav: VehicleCommands, params: ParamStore, out: str = "udp:127.0.0.1:14550",
                 sysid: int | None = None, compid: int = 1, home: Home | None = None,
                 wall_clock: Callable[[], float] = time.monotonic, mission_timeout_s: float = 0.25,
                 mission_retries: int = 20, events_period_us: int = 10_000, signing: Signing | None = None):
        self.nav = nav
        self.params = params
        self.wall_clock = wall_clock
        self.sysid = int(sysid if sysid is not None else self._setting("sysid"))
        self.compid = int(compid)
        nav_home = getattr(nav, "home", None)
        self.home = home if home is not None else nav_home if isinstance(nav_home, Home) else Home(*JEZERO_HOME)
        self.link = UdpLink(out, self.sysid, self.compid, wall_clock)
        self.mav = self.link.mav
        self._rx_poll = _readiness(self.link.sock)
        self.signing = signing if signing is not None else Signing(None)
        self.signing.prepare_outgoing(self.mav)
        self.refused = {"unsigned": 0, "forged": 0, "replayed": 0, "not_gcs_sysid": 0}
        self._refused_told: set = set()
        self.t_us = 0
        self.events_period_us = int(events_period_us)
        self._next_events = 0
        self._status_t = -1
        self._status: Any = None

        defaults = {"HEARTBEAT": HEARTBEAT_HZ}
        for fname, names in STREAM_GROUPS.items():
            for n in names:
                defaults[n] = float(self._setting(fname))
        self.schedule = tm.Schedule(defaults)
        self.ctx = tm.TelemetryContext(self.mav, self.home, self._capabilities(), 0x4D415253_00000000 | self.sysid)
        self.commands = CommandHandler(nav, lambda: self.home, self, self._takeoff_alt, params)
        self.missions = MissionProtocol(nav, self.mav, self.link.send, self.announce, self._send_mission_current,
                                        wall_clock, mission_timeout_s, mission_retries,
                                        current_seq=lambda: int(self._vehicle_status().mission_seq),
                                        guided=self._guided_item)
        self.paramproto = ParamProtocol(params, self.mav, self.link.send, self.announce,
                                        pace=lambda: int(self._setting("param_pace")))
        # SYSID_THISMAV tells the truth: the id in use (mars-sitl --instance N: 1 + N) is on the table, and
        # a change while running is refused (the listener below) instead of showing an id the vehicle lacks
        if SYSID_PARAM in params and params.get(SYSID_PARAM) != self.sysid:
            params.set(SYSID_PARAM, float(self.sysid), save=False)
        params.on_change(self._param_changed)

        self._recent: dict[tuple, tuple[float, Result]] = {}
        self._refusals: dict[str, float] = {}
        self._hb_wall = -math.inf                  # wall time of the last HEARTBEAT sent
        self._gcs_seen: float | None = None
        self._link_lost: bool | None = None        # None: never up
        self.ignored = 0                           # messages not for us / not handled
        self._text_id = 0                          # id of the last multi-chunk STATUSTEXT

    # ---- settings ------------------------------------------------------------------------------------
    def _setting(self, fname: str) -> float:
        f = _SETTINGS_FIELDS[fname]
        name = f.metadata["mav_name"]
        return self.params.get(name) if name in self.params else f.default

    def _takeoff_alt(self) -> float:
        return self.params.get(TAKEOFF_PARAM) if TAKEOFF_PARAM in self.params else TAKEOFF_FALLBACK_M

    def _param_changed(self, spec: ParamSpec, value: float) -> None:
        if spec.component != "gcs":
            return
        if spec.name == SYSID_PARAM and int(value) != self.sysid:
            raise ValueError(f"this vehicle is system {self.sysid} (mars-sitl --instance N: 1 + N); the id "
                             "cannot change while it runs")
        for fname, names in STREAM_GROUPS.items():
            if _SETTINGS_FIELDS[fname].metadata["mav_name"] == spec.name:
                for n in names:
                    self.schedule.set_default(n, value)

    def _capabilities(self) -> int:
        caps = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)
        lat, lon = int(self.home.lat_deg * 1e7), int(self.home.lon_deg * 1e7)
        probes = (
            (M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
             MissionItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, param1=50.0,
                         x=lat, y=lon, mission_type=M.MAV_MISSION_TYPE_FENCE)),
            (M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
             MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_RALLY_POINT, x=lat, y=lon, z=5.0,
                         mission_type=M.MAV_MISSION_TYPE_RALLY)),
        )
        for bit, item in probes:
            try:
                if self.nav.validate_item(item).code == 0:
                    caps |= bit
            except Exception:           # a navigator that cannot even judge the item does not store it
                log.exception("navigator validate_item failed on a %s probe", mavlink.enums[
                    "MAV_MISSION_TYPE"][item.mission_type].name)
        return caps

    @property
    def local_address(self) -> tuple[str, int]:
        """(host, port) the endpoint sends from and receives on."""
        return self.link.local_address

    # ---- the per-step entry --------------------------------------------------------------------------
    def service(self, t_us: int) -> None:
        """Do what is due at simulation time ``t_us`` (µs); never blocks."""
        self.t_us = t_us
        if self.signing.enabled:
            self.signing.prepare_outgoing(self.mav)
        if self._rx_poll is None or self._rx_poll(0):     # the idle link costs one epoll check a step
            for msg, sender in self.link.receive():
                self._dispatch(msg, sender)
        if t_us >= self.schedule.next_due:
            self._streams(t_us)
        if self.wall_clock() - self._hb_wall >= HEARTBEAT_WALL_S:
            self._send_now("HEARTBEAT")         # slower than real time: ground stations still get 1 Hz
            self._hb_wall = self.wall_clock()
        if t_us >= self._next_events:
            self._next_events = t_us + self.events_period_us
            self._events()
        if self.paramproto.streaming:
            self.paramproto.service()
        if self.missions.busy:
            self.missions.poll()
        if self._link_lost is False and self.wall_clock() - self._gcs_seen > self._setting("link_timeout"):
            self._set_link(lost=True)

    def close(self) -> None:
        self.link.close()
        if self._rx_poll is not None:
            self._rx_poll.__self__.close()

    def stats(self) -> dict:
        """Counters of the GCS link: every datagram received is a message used, or counted as bad, unknown,
        not for us (``ignored``) or refused (signing / MAV_GCS_SYSID)."""
        st = self.link.stats
        return {"datagrams": st.datagrams, "messages": st.messages, "bad_datagrams": st.bad_datagrams,
                "unknown_msgid": st.unknown, "ignored": self.ignored, "refused": dict(self.refused),
                "oversized": st.oversized, "peers_refused": st.peers_refused, "send_errors": st.send_errors,
                "signing": self.signing.enabled}

    # ---- status, streams, events ---------------------------------------------------------------------
    def _vehicle_status(self) -> Any:
        if self._status_t != self.t_us or self._status is None:
            self._status = self.nav.status()
            self._status_t = self.t_us
        return self._status

    def _streams(self, t_us: int) -> None:
        due = self.schedule.pop_due(t_us)
        st = self._vehicle_status()
        for name in due:
            self.link.send(tm.BUILDERS[name](self.ctx, st, t_us))
        if "HEARTBEAT" in due:
            self._hb_wall = self.wall_clock()
        self.link.expire_peers()

    def _send_now(self, name: str) -> None:
        self.link.send(tm.BUILDERS[name](self.ctx, self._vehicle_status(), self.t_us))

    def _send_mission_current(self) -> None:
        self._status = None              # the current item may just have changed
        self._send_now("MISSION_CURRENT")

    def _events(self) -> None:
        for ev in self.nav.drain_events():
            if ev.kind == "statustext":
                self.announce(ev.severity, ev.text)
            elif ev.kind == "item_reached":
                self.link.send(self.mav.mission_item_reached_encode(max(0, ev.seq)))
            elif ev.kind == "mission_current":
                self._send_mission_current()
            elif ev.kind == "home":
                new = self._vehicle_status().extra.get("home") if self._vehicle_status().extra else None
                if isinstance(new, Home):
                    self.home = self.ctx.home = new
                self._send_now("HOME_POSITION")
                self._send_now("GPS_GLOBAL_ORIGIN")
            else:
                log.warning("unknown navigator event %r", ev.kind)

    def announce(self, severity: int, text: str) -> None:
        """STATUSTEXT, split into 50-character chunks (MAVLink 2 id/chunk_seq) when longer."""
        data = text.encode("utf-8", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.link.send(self.mav.statustext_encode(severity, data))
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        for k, chunk in enumerate(chunks):
            self.link.send(self.mav.statustext_encode(severity, chunk, self._text_id, k))

    # ---- TelemetryPort (used by the command handler) -------------------------------------------------
    def request(self, msg_id: int, p2: float = math.nan) -> bool:
        name = tm.MSG_IDS.get(msg_id)
        if name is None:
            return False
        self._send_now(name)
        return True

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        name = tm.MSG_IDS.get(msg_id)
        if name is None or name in tm.ON_REQUEST_ONLY or interval_us < -1:
            return False
        if interval_us == 0:
            self.schedule.reset_default(name, self.t_us)
        elif not self.schedule.set_interval(name, 0 if interval_us == -1 else int(interval_us), self.t_us):
            self._capped(name)
        return True

    def _capped(self, name: str) -> None:
        """A stream asked faster than the cap: flown at the cap, said once (telemetry.MAX_STREAM_HZ)."""
        self._tell_once("stream-cap", f"{name}: streams are capped at {tm.MAX_STREAM_HZ:g} Hz")

    def interval_us(self, msg_id: int) -> int | None:
        name = tm.MSG_IDS.get(msg_id)
        if name is None or name in tm.ON_REQUEST_ONLY:
            return None
        us = self.schedule.interval_us.get(name, 0)
        self.link.send(self.mav.message_interval_encode(msg_id, us if us > 0 else -1))
        return us

    def _data_stream(self, m: Any) -> None:
        """REQUEST_DATA_STREAM (ArduPilot's stream groups, :data:`telemetry.DATA_STREAMS`): start_stop 1 with
        a rate > 0 streams the group's messages at that rate (sim-time Hz, at most the cap), start_stop 0 or
        rate 0 stops them.
        There is no answer in the protocol; an unknown group is announced once a second."""
        names = tm.DATA_STREAMS.get(int(m.req_stream_id))
        if names is None:
            self._refuse("datastream", f"REQUEST_DATA_STREAM: stream {m.req_stream_id} unknown")
            return
        on = bool(m.start_stop) and m.req_message_rate > 0
        interval = int(round(1e6 / m.req_message_rate)) if on else 0
        for name in names:
            if not self.schedule.set_interval(name, interval, self.t_us):
                self._capped(name)

    # ---- receiving -----------------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0)
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _tell_once(self, key, text: str) -> None:
        if key not in self._refused_told:
            self._refused_told.add(key)
            self.announce(M.MAV_SEVERITY_WARNING, text)

    def _may_command(self, name: str, msg: Any, partner: tuple[int, int]) -> bool:
        gcs = int(self._setting("gcs_sysid"))
        if gcs == 0 or partner[0] == gcs or name not in _COMMANDING:
            return True
        if name in ("COMMAND_LONG", "COMMAND_INT") and msg.command in _TELEMETRY_COMMANDS:
            return True
        self.refused["not_gcs_sysid"] += 1
        self._tell_once(("sysid", partner[0]), f"system {partner[0]} may not command (MAV_GCS_SYSID {gcs})")
        if name in ("COMMAND_LONG", "COMMAND_INT"):
            self.link.send(self.mav.command_ack_encode(msg.command, M.MAV_RESULT_DENIED, 0, 0, *partner))
        return False

    def _dispatch(self, msg: Any, sender: tuple[str, int] | None = None) -> None:
        name = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if partner == (self.sysid, self.compid):
            return                       # our own traffic looped back
        why = self.signing.verify(msg)
        if why:
            self.refused[why] += 1
            self._tell_once(why, f"signing: {why} {name} from sys {partner[0]} refused")
            return
        if name == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                self._gcs_heartbeat()
                if sender is not None:
                    self.link.protect(sender)
            return
        if not self._for_us(msg):
            self.ignored += 1
            return
        if not self._may_command(name, msg, partner):
            return
        if sender is not None and name in _COMMANDING:
            self.link.protect(sender)
        try:
            if name == "COMMAND_LONG":
                self._command(from_command_long(msg), partner)
            elif name == "COMMAND_INT":
                self._command(from_command_int(msg), partner)
            elif name in self.missions.handlers:
                self.missions.handle(name, msg, partner)
            elif name in _PARAM_MSGS:
                self.paramproto.handle(name, msg)
            elif name == "SET_MODE":
                self._set_mode_message(msg, partner)
            elif name == "SET_POSITION_TARGET_LOCAL_NED":
                self._target_local(msg)
            elif name == "SET_POSITION_TARGET_GLOBAL_INT":
                self._target_global(msg)
            elif name == "REQUEST_DATA_STREAM":
                self._data_stream(msg)
            elif name == "SETUP_SIGNING":
                self._setup_signing(msg, partner)
            else:
                self.ignored += 1
        except Exception:
            # a bug on our or the navigator's side must not take the link down: log it, tell the GCS
            log.exception("handling %s failed", name)
            self.announce(M.MAV_SEVERITY_ERROR, f"internal error handling {name}")

    def _setup_signing(self, m: Any, partner: tuple[int, int]) -> None:
        """SETUP_SIGNING (no answer in the protocol; the outcome is announced, never the key)."""
        key = bytes(bytearray(m.secret_key))
        if len(key) != 32:
            self.announce(M.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: the key must be 32 bytes")
            return
        try:
            self.signing.set_key(key, int(m.initial_timestamp))
        except OSError as exc:
            self.announce(M.MAV_SEVERITY_ERROR, f"SETUP_SIGNING: key not saved ({exc.strerror or exc}); "
                                                "signing state unchanged on disk")
        self.signing.prepare_outgoing(self.mav)
        self._refused_told.clear()
        self.announce(M.MAV_SEVERITY_NOTICE, f"signing {'on' if self.signing.enabled else 'off'} "
                                             f"(SETUP_SIGNING from system {partner[0]})")

    def _gcs_heartbeat(self) -> None:
        self._gcs_seen = self.wall_clock()
        if self._link_lost is not False:
            self._set_link(lost=False)

    def _set_link(self, lost: bool) -> None:
        first = self._link_lost is None
        self._link_lost = lost
        self.nav.gcs_link(lost)
        if lost:
            self.announce(M.MAV_SEVERITY_CRITICAL,
                          f"GCS link lost: no GCS heartbeat for {self._setting('link_timeout'):g} s")
        elif not first:
            self.announce(M.MAV_SEVERITY_NOTICE, "GCS link regained")

    def _command(self, cmd: Any, partner: tuple[int, int]) -> None:
        key = (cmd.command, partner, tuple(map(repr, cmd[1:9])))
        now = self.wall_clock()
        cached = self._recent.get(key)
        if cmd.confirmation > 0 and cached is not None and now - cached[0] < RETRY_WINDOW_S:
            result = cached[1]
        else:
            try:
                result = self.commands.execute(cmd)
            except Exception:
                log.exception("command %d failed", cmd.command)
                result = Result(FAILED, f"command {cmd.command} failed (internal error)")
            if not isinstance(result, Result):
                result = Result(*result) if isinstance(result, tuple) else Result(FAILED, "bad navigator answer")
            self._recent[key] = (now, result)
            if len(self._recent) > 64:
                self._recent = {k: v for k, v in self._recent.items() if now - v[0] < RETRY_WINDOW_S}
        self._status = None                  # the command may have changed the state the next stream shows
        self.link.send(self.mav.command_ack_encode(cmd.command, int(result.code), 0, 0, partner[0], partner[1]))
        if result.code != ACCEPTED and result.text:
            self.announce(M.MAV_SEVERITY_WARNING, result.text)

    def _set_mode_message(self, msg: Any, partner: tuple[int, int]) -> None:
        result = self.commands.apply_mode(decode_set_mode_message(msg.base_mode, msg.custom_mode))
        self._status = None
        # like ArduPilot: a COMMAND_ACK whose command is the SET_MODE message id
        self.link.send(self.mav.command_ack_encode(M.MAVLINK_MSG_ID_SET_MODE, int(result.code), 0, 0, *partner))
        if result.code != ACCEPTED and result.text:
            self.announce(M.MAV_SEVERITY_WARNING, result.text)

    # ---- guided setpoints ----------------------------------------------------------------------------
    def _guided_item(self, item: MissionItem) -> Any:
        """A guided mission item (``current`` 2 goto, 3 altitude only): in GUIDED only, as ArduCopter."""
        from ..vehicle_api import MissionResult

        if self._vehicle_status().mode != Mode.GUIDED:
            return MissionResult(M.MAV_MISSION_ERROR, "not in GUIDED")
        r = self.commands.guided_item(item)
        self._status = None
        return MissionResult(M.MAV_MISSION_ACCEPTED if r.code == ACCEPTED else M.MAV_MISSION_ERROR, r.text)

    def _refuse(self, key: str, text: str) -> None:
        now = self.wall_clock()
        if now - self._refusals.get(key, -math.inf) >= REFUSAL_REPEAT_S:
            self._refusals[key] = now
            self.announce(M.MAV_SEVERITY_WARNING, text)

    def _guided_target(self, kind: str, pos: tuple | None, vel: tuple | None, yaw: float | None) -> None:
        if self._vehicle_status().mode != Mode.GUIDED:
            self._refuse(kind + "mode", f"{kind} ignored: not in GUIDED")
            return
        if pos is None and vel is None:
            self._refuse(kind + "mask", f"{kind} ignored: type_mask ignores position and velocity")
            return
        r = self.nav.set_position_target(pos, vel, yaw)
        self._status = None
        if r.code != ACCEPTED:
            self._refuse(kind + "nav", f"{kind} refused: {r.text or r.code}")

    @staticmethod
    def _mask(m: Any) -> tuple[bool, bool, bool]:
        t = m.type_mask
        return (not t & 0b111, not t & 0b111000, not t & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE)

    def _target_local(self, m: Any) -> None:
        """Frames: LOCAL_NED 1 (from home), LOCAL_OFFSET_NED 7 (position offset from the vehicle, NED
        velocity), BODY_NED 8 / BODY_OFFSET_NED 9 (offset and velocity in the heading frame: x forward, y right,
        z down, as ArduCopter reads them)."""
        kind = "POS_TARGET_LOCAL"
        use_pos, use_vel, use_yaw = self._mask(m)
        pos = (m.x, m.y, m.z) if use_pos else None
        vel = (m.vx, m.vy, m.vz) if use_vel else None
        frame = m.coordinate_frame
        if frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
            st = self._vehicle_status()
            n, e, d = (float(v) for v in st.position_ned)
            if frame != M.MAV_FRAME_LOCAL_OFFSET_NED:
                _, _, yaw = tm.quat_to_euler(st.attitude_q)
                cy, sy = math.cos(yaw), math.sin(yaw)
                if pos is not None:
                    pos = (cy * m.x - sy * m.y, sy * m.x + cy * m.y, m.z)
                if vel is not None:
                    vel = (cy * m.vx - sy * m.vy, sy * m.vx + cy * m.vy, m.vz)
            if pos is not None:
                pos = (n + pos[0], e + pos[1], d + pos[2])
        elif frame != M.MAV_FRAME_LOCAL_NED:
            self._refuse(kind + "frame", f"{kind}: frame {frame} not supported (1, 7, 8, 9)")
            return
        self._guided_target(kind, pos, vel, m.yaw if use_yaw else None)

    def _target_global(self, m: Any) -> None:
        kind = "POS_TARGET_GLOBAL"
        use_pos, use_vel, use_yaw = self._mask(m)
        pos = None
        if use_pos:
            if m.coordinate_frame in GLOBAL_AMSL_FRAMES:
                h = m.alt - self.home.alt_m
            elif m.coordinate_frame in GLOBAL_REL_FRAMES:
                h = m.alt
            else:
                self._refuse(kind + "frame", f"{kind}: frame {m.coordinate_frame} not supported (0, 3, 5, 6)")
                return
            n, e, _ = self.home.to_ned(m.lat_int / 1e7, m.lon_int / 1e7, self.home.alt_m)
            pos = (n, e, -h)
        self._guided_target(kind, pos, (m.vx, m.vy, m.vz) if use_vel else None, m.yaw if use_yaw else None)


__all__ = ["GcsEndpoint"]
