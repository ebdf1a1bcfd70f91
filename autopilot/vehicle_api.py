"""The contract between the vehicle's navigator (modes, mission executor, failsafes: ``autopilot.navigation``)
and its ground-station endpoint (MAVLink over UDP: ``autopilot.gcs``).

The endpoint owns every MAVLink detail (packing, protocols, retries, streams); the navigator owns what the
vehicle does, on simulation time.  They meet only here: the endpoint calls the navigator's commands with
SI-unit, home-relative arguments and gets back a MAV_RESULT (or MAV_MISSION_RESULT) with a reason, and reads
its status snapshot and drains its events to publish.  Frames: local NED (m) from home, yaw (rad, 0 north,
positive east), speeds m/s; global positions as (lat deg, lon deg, alt m above the home reference).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple, Protocol


class Mode(IntEnum):
    """The vehicle's own modes, numbered as ArduCopter's custom modes (what MAVProxy sends for a COAXIAL)."""

    STABILIZE = 0   # never flown here: refused (no pilot); listed so a GCS's mode list is complete
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17


class LandedState(IntEnum):      # MAV_LANDED_STATE
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Result(NamedTuple):
    """A command's outcome: ``code`` is a MAV_RESULT (0 accepted, 1 temporarily rejected, 2 denied,
    3 unsupported, 4 failed, ...); ``text`` says why when it is not accepted (sent as STATUSTEXT)."""

    code: int
    text: str = ""


class MissionResult(NamedTuple):
    """``code`` is a MAV_MISSION_RESULT (0 accepted, 2 unsupported frame, 3 unsupported, 5 invalid,
    6-12 invalid param1..7, 13 invalid sequence, ...)."""

    code: int
    text: str = ""


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (legacy float MISSION_ITEM converted on receipt):
    ``x``/``y`` are lat/lon degE7 for global frames, metres x 1e4 for local frames; ``z`` altitude (m) as the
    frame says.  ``mission_type`` 0 mission, 1 fence, 2 rally."""

    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0
    mission_type: int = 0


@dataclass
class Event:
    """Something the endpoint must publish once: ``kind`` 'statustext' (severity MAV_SEVERITY, text),
    'mission_current' (seq), 'item_reached' (seq), 'home' (home changed)."""

    kind: str
    seq: int = -1
    severity: int = 6
    text: str = ""


@dataclass
class VehicleStatus:
    """The navigator's snapshot for telemetry (read every stream tick; cheap to build)."""

    t_us: int = 0
    armed: bool = False
    mode: Mode = Mode.LOITER
    landed_state: LandedState = LandedState.ON_GROUND
    position_ned: tuple = (0.0, 0.0, 0.0)     # m, estimate
    velocity_ned: tuple = (0.0, 0.0, 0.0)     # m/s, estimate
    attitude_q: tuple = (1.0, 0.0, 0.0, 0.0)  # (w, x, y, z) body FRD -> NED, estimate
    rates_frd: tuple = (0.0, 0.0, 0.0)        # rad/s
    target_ned: tuple | None = None           # current position setpoint (m), None when idle
    wp_distance_m: float = 0.0                # to the active mission / guided target
    target_bearing_rad: float = 0.0
    mission_seq: int = 0                      # current mission item
    mission_count: int = 0
    mission_state: int = 1                    # MISSION_STATE (1 no mission, 2 not started, 3 active, 4 paused, 5 complete)
    battery_remaining_pct: float = 100.0
    battery_voltage_v: float = 25.2
    battery_current_a: float = 0.0
    battery_consumed_wh: float = 0.0
    ekf_healthy: bool = True
    ekf_flags: int = 0                        # ESTIMATOR_STATUS_FLAGS
    ekf_variances: tuple = (0.0, 0.0, 0.0, 0.0, 0.0)   # velocity, pos horiz, pos vert, compass, terrain
    sensors_present: int = 0                  # MAV_SYS_STATUS_SENSOR bits
    sensors_enabled: int = 0
    sensors_health: int = 0
    prearm_ok: bool = False
    failsafe: str = ""                        # active failsafe cause, "" if none
    speed_mps: float = 0.0                    # horizontal cruise speed in use
    extra: dict = field(default_factory=dict)


class VehicleCommands(Protocol):
    """What the GCS endpoint may ask of the navigator.  All return a Result; none blocks."""

    def arm(self, force: bool = False) -> Result: ...
    def disarm(self, force: bool = False) -> Result: ...
    def set_mode(self, mode: Mode) -> Result: ...
    def takeoff(self, altitude_m: float) -> Result: ...           # height above home
    def land(self) -> Result: ...
    def return_to_launch(self) -> Result: ...
    def start_mission(self, first: int = 0, last: int = -1) -> Result: ...
    def set_current(self, seq: int) -> Result: ...
    def change_speed(self, speed_mps: float) -> Result: ...
    def reposition(self, ned: tuple, yaw: float | None) -> Result: ...      # GUIDED goto, m NED (NaN: unchanged)
    def set_position_target(self, ned: tuple | None, velocity: tuple | None, yaw: float | None) -> Result: ...
    def validate_item(self, item: MissionItem) -> MissionResult: ...     # before accepting an upload
    def set_mission(self, items: list[MissionItem], mission_type: int = 0) -> MissionResult: ...
    def mission(self, mission_type: int = 0) -> list[MissionItem]: ...
    def gcs_link(self, lost: bool) -> None: ...      # the endpoint judges link loss (wall clock) and says so
    def status(self) -> VehicleStatus: ...
    def drain_events(self) -> list[Event]: ...
