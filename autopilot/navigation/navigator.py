"""The vehicle's navigator: modes, mission executor, takeoff/landing phases, failsafes, battery.

``Navigator(core, params, home)`` is both the ``VehicleCommands`` the GCS endpoint calls
(``autopilot.vehicle_api``) and the ``Guidance`` the flight core steps every control period
(``update(t, est, landed) -> GuidanceOutput``).  It arms and disarms the core itself, returns ``setpoint=None``
while armed on the ground (idle, rotors at speed) and does its own touchdown detection (``landing`` is always
False).  Simulation time ``t`` from ``update`` is its only clock; commands act from the next update.

Frames: NED (m) from home on the ground, positions of the centre of mass (the CoM rests ~0.19 m above the
ground: ``ground_z`` is the estimate's z when resting, taken at arming); heights are -z; yaw rad (0 north).

What it flies (each a queue of tasks, see ``tasks.Task``):

- takeoff: spin-up (armed at idle until ``TKOFF_SPINUP`` s after arming), then a vertical leg with the boost
  acceleration ``TKOFF_ACCEL``; below ``TKOFF_BOOST_H`` the horizontal position loop is released (the
  horizontal setpoint follows the estimate, no horizontal feed-forward: only the attitude/rate loops and the
  velocity damping act, our approximation of Ingenuity's rate-only early takeoff), then the horizontal target
  is frozen where the vehicle is and the climb continues to the height.
- goto: a jerk-limited straight leg (``profile.Leg``) at WPNAV_SPEED / _UP / _DN, stopping at the point;
  reached when the reference has arrived and the estimate is within the acceptance radius horizontally and
  WP_ALT_TOL vertically (so a reach always means the vehicle is there, whatever the radius).
- land: the reference descends at LAND_SPEED_HIGH, slows (acceleration-limited) to LAND_SPEED by
  LAND_FINAL_H above the ground and keeps that fixed speed to touchdown; the horizontal position is held (the
  vehicle levels); below LAND_CAM_OFF_H the estimator's camera is switched off
  (``estimator.set_camera_enabled(False)``, if it has it).  Touchdown: for LAND_DET_TIME the estimate's
  vertical speed is below LAND_DET_VZ, its z has not descended by more than 5 cm, and the thrust demand (from
  the commanded collective) is below LAND_DET_THR of hover; then it disarms.  The same detector runs in every
  other task (goto, hold, seek, velocity, track, the takeoff's climb) while the estimate is within 0.3 m of
  the resting height, so a vehicle brought down onto the ground by any target disarms too (announced with
  the mode and task).

GUIDED targets are checked against the ground, the fence, NAV_ALT_MAX, NAV_VEL_MAX_XY / _UP / _DN and NaN/inf
before they are flown (a streamed position on the ground is a landing there), and a velocity stream that stops
holds after GUID_TIMEOUT: see ``modes/guided.py``.  A speed change above NAV_VEL_MAX_XY is flown at it
(announced).

Modes: GUIDED (takeoff, reposition, position/velocity targets), AUTO (the mission), LOITER (hold where it
is), RTL (climb to RTL_ALT if lower, home, land), LAND (here), BRAKE (hard stop, hold).  STABILIZE is refused
(no pilot).  Boot mode LOITER: the hold mode (PX4 HOLD, what MAVSDK expects) and harmless on the ground.
Where the parts live: the tasks and their profiles in ``tasks`` (touchdown detection in ``touchdown``), each
mode's rules in ``modes/<mode>.py`` behind ``modes.ModeRules`` (GUIDED's commands in ``modes/guided.py``,
the mission items' tasks in ``modes/auto.py``), failsafe dispatch in ``failsafe_actions`` beside the monitor
(``failsafe``), telemetry in ``status``.  This class keeps the state and delegates.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..control.base import Setpoint
from ..core import GuidanceOutput
from ..geodesy import Home
from ..vehicle_api import Event, LandedState, MissionItem, MissionResult, Mode, Result, VehicleStatus
from . import failsafe_actions, status
from . import mission as M
from . import tasks as T
from .battery import Battery
from .executor import MS_COMPLETE, MS_NOT_STARTED, MS_PAUSED, MissionExecutor
from .failsafe import FailsafeMonitor
from .modes import RULES, auto, guided
from .params import NavParams
from .profile import ZERO, YawMove
from .status import EKF_OK_FLAGS
from .tasks import Task
from .touchdown import TouchdownDetector

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
EKF_CHECK_PERIOD = 0.1     # s between estimator-health reads

_Task = Task      # the former name


class Navigator:
    def __init__(self, core, params: NavParams | None = None, home: Home | None = None):
        self.core = core
        self.params = params or NavParams()
        self.home = home or Home(0.0, 0.0, 0.0)
        self.battery = Battery(self.params)
        self.mode = Mode.LOITER
        self.armed = False
        self.flying = False
        self.t = 0.0
        self.t_armed = 0.0
        self.ground_z = 0.0
        self._est_p = (0.0, 0.0, 0.0)
        self._est_v = (0.0, 0.0, 0.0)
        self._est_q = (1.0, 0.0, 0.0, 0.0)
        self._est_w = (0.0, 0.0, 0.0)
        self._est_yaw = 0.0
        self._have_est = False
        self.ref_p = (0.0, 0.0, 0.0)
        self.ref_v = ZERO
        self.ref_yaw = 0.0
        self._yaw_move: YawMove | None = None
        self.tasks: deque[Task] = deque()
        self.events: list[Event] = []
        self.ex = MissionExecutor(self.home, self.params, lambda ev: self.events.append(ev))
        self.speed = self.params.wp_speed
        self.fs = FailsafeMonitor()
        self._ekf_next = 0.0
        self._ekf_healthy = True
        self._ekf_levelled = True
        self._ekf_reasons: tuple = ()
        self._ekf_flags = EKF_OK_FLAGS
        self._ekf_var = (0.0,) * 5
        self._camera_off = False
        self.touchdown = TouchdownDetector()
        self._target_sp: tuple | None = None
        self._clamp_said: tuple = ()       # GUIDED velocity limits last announced
        self._thrust_k = self._thrust_slope()
        self.reach_log: list[dict] = []     # per reached item: seq, t, horizontal/vertical error (m)

    # ================================================================ helpers
    def _thrust_slope(self):
        """(u_trim collective, d(T/T_hover)/d theta_s0) from the hover model: thrust demand from the command."""
        model = getattr(self.core, "model", None)
        if model is None:
            return None
        d = model.force_moment_derivatives()
        return float(model.u_trim[0]), float(d[0, 0]) / (model.mass * model.gravity)

    def _thrust_frac(self) -> float | None:
        rec = getattr(self.core, "record", None)
        cmd = getattr(rec, "command", None) if rec is not None else None
        if cmd is None or self._thrust_k is None:
            return None
        u0, k = self._thrust_k
        return 1.0 + k * (float(cmd.u[0]) - u0)

    def _say(self, text: str, severity: int = SEV_INFO) -> None:
        self.events.append(Event("statustext", severity=severity, text=text))   # the endpoint chunks > 50

    def _height(self) -> float:
        """Height of the estimate's CoM above its resting height (m)."""
        return self.ground_z - self._est_p[2]

    def _estimator(self):
        return getattr(self.core, "estimator", None) if getattr(self.core, "feedback", "truth") == "ekf" else None

    def _set_camera(self, enabled: bool) -> None:
        est = self._estimator()
        fn = getattr(est, "set_camera_enabled", None) if est is not None else None
        if fn is not None:
            fn(enabled)
        self._camera_off = not enabled

    def _read_ekf(self) -> None:
        status.read_ekf(self)

    # ================================================================ Guidance
    def update(self, t: float, est, landed: bool = False) -> GuidanceOutput:
        dt = t - self.t if self._have_est else 0.0
        self.t = t
        self._est_p = tuple(np.asarray(est.position, dtype=float).tolist())
        self._est_v = tuple(np.asarray(est.velocity, dtype=float).tolist())
        self._est_q = tuple(np.asarray(est.quaternion, dtype=float).tolist())
        self._est_w = tuple(np.asarray(est.rates, dtype=float).tolist())
        w0, x, y, z = self._est_q
        self._est_yaw = math.atan2(2 * (w0 * z + x * y), 1 - 2 * (y * y + z * z))
        if not self._have_est:
            self._have_est = True
            self.ground_z = self._est_p[2]
            self.ref_yaw = self._est_yaw
            self.events.append(Event("home"))     # home is known: the endpoint publishes HOME_POSITION now
        core = self.core
        if not self.armed and core.armed:     # a shell that reset the core armed: the navigator owns arming
            core.disarm()
        tf = self._thrust_frac() if self.armed else None
        self.battery.step(dt, self.battery.power(self.armed, tf if self.flying else None))
        if t >= self._ekf_next:
            self._ekf_next = t + EKF_CHECK_PERIOD
            self._read_ekf()
        failsafe_actions.check_failsafes(self)
        if not self.armed:
            if not self.flying:
                self.ground_z = self._est_p[2]
                self.ref_p, self.ref_v, self.ref_yaw = self._est_p, ZERO, self._est_yaw
            self._target_sp = None
            return GuidanceOutput(None, False)
        if (self.params.disarm_delay > 0 and not self.flying and not self.tasks
                and t - self.t_armed > self.params.disarm_delay):
            self._do_disarm("Disarming: idle on the ground")
            return GuidanceOutput(None, False)
        sp = self._run_tasks(t, tf)
        self._target_sp = None if sp is None else self.ref_p
        return GuidanceOutput(sp, False)

    # ---- the task queue
    def _run_tasks(self, t: float, tf: float | None) -> Setpoint | None:
        out = None
        for _ in range(8):      # tasks that complete at once hand over within the same step
            if not self.tasks and not self._refill():
                return None     # on the ground with nothing to fly: idle
            task = self.tasks[0]
            if not task.started:
                task.started, task.t_start = True, t
                T.start(self, task, t)
            out, done = T.step(self, task, t, tf)
            if not done:
                return out
            if self.tasks and self.tasks[0] is task:
                self.tasks.popleft()
            if not self.armed:
                return None
        return out

    def _refill(self) -> bool:
        """The queue ran dry: what the mode flies next (AUTO: the next mission item), else hold (flying) or
        idle (on the ground)."""
        more = RULES[self.mode].refill(self)
        if more:
            self.tasks.extend(more)
            return True
        if self.flying:
            self.tasks.append(Task("hold"))
            return True
        return False

    def _yaw(self, t: float) -> float:
        if self._yaw_move is not None:
            self.ref_yaw = self._yaw_move.at(t)
            if t >= self._yaw_move.t_end:
                self._yaw_move = None
        return self.ref_yaw

    def _emit(self, p, v, a, t: float) -> Setpoint:
        self.ref_p, self.ref_v = p, v
        return Setpoint(position=np.array(p), yaw=self._yaw(t), velocity=np.array(v), acceleration=np.array(a))

    def _reached(self, seq: int, dh: float = 0.0, dv: float = 0.0) -> None:
        self.events.append(Event("item_reached", seq=seq))
        self.reach_log.append({"seq": seq, "t": self.t, "error_m": dh, "vertical_error_m": dv})

    def _touchdown(self, where: str = "") -> None:
        """On the ground: disarm (a landing's touchdown, or any other task's: ``where`` names mode and task)."""
        self._say(f"Landed: touchdown detected in {where}, disarming" if where
                  else "Landed: touchdown detected, disarming", SEV_INFO)
        self.ground_z = self._est_p[2]
        self._do_disarm(None)

    def _set_speed(self, v: float) -> None:
        self.speed = min(v, self.params.vel_max_xy)

    def _start_auto(self, restart: bool = False) -> None:
        auto.start_auto(self, restart)

    # ================================================================ modes
    def _enter(self, mode: Mode) -> None:
        """Switch mode (checks done by the caller) and replace what the vehicle does."""
        prev = self.mode
        self.mode = mode
        if prev == Mode.AUTO and mode != Mode.AUTO:
            self.ex.pause()
        if not self.armed:
            return
        self.tasks.clear()
        rules = RULES[mode]
        if not self.flying:
            rules.on_ground(self)
            return
        self.tasks.extend(rules.tasks(self))

    def set_mode(self, mode: Mode) -> Result:
        try:
            mode = Mode(int(mode))
        except ValueError:
            return Result(UNSUPPORTED, f"Mode {mode} unknown")
        rules = RULES[mode]
        bad = rules.refuse(self)
        if bad:
            return Result(DENIED, bad)
        if mode == self.mode and not rules.reenter(self):
            return Result(ACCEPTED)
        self._enter(mode)
        return Result(ACCEPTED)

    # ================================================================ commands
    def _prearm(self) -> tuple[int, str] | None:
        """(code, reason) of the first failed pre-arm check, None if all pass."""
        P = self.params
        if not RULES[self.mode].armable:
            return DENIED, f"mode {self.mode.name} not armable"
        if not self._have_est:
            return TEMP_REJECTED, "no state estimate yet"
        if not self._ekf_healthy:
            why = ", ".join(self._ekf_reasons)
            return TEMP_REJECTED, "estimator unhealthy" + (f" ({why})" if why else "")
        if not self._ekf_levelled:
            return TEMP_REJECTED, "estimator not levelled yet"
        w, x, y, z = self._est_q
        tilt = math.acos(max(-1.0, min(1.0, 1 - 2 * (x * x + y * y))))
        if tilt > P.arm_tilt_max:
            return DENIED, f"tilted {math.degrees(tilt):.0f} deg (max {math.degrees(P.arm_tilt_max):.0f})"
        if math.sqrt(sum(c * c for c in self._est_v)) > 0.2:
            return TEMP_REJECTED, "vehicle moving"
        pct = self.battery.remaining_pct()
        if pct < P.batt_arm_pct:
            return DENIED, f"battery {pct:.0f} % below BATT_ARM_PCT {P.batt_arm_pct:.0f} %"
        if self.fs.active:
            return DENIED, f"failsafe active: {self.fs.active}"
        if self.mode == Mode.AUTO:
            r = self.ex.flyable()
            if r:
                return DENIED, r
        return None
    def arm(self, force: bool = False) -> Result:
        if self.armed:
            return Result(ACCEPTED)
        if self.flying:
            return Result(DENIED, "Arm: vehicle not on the ground")
        if not force:
            bad = self._prearm()
            if bad:
                return Result(bad[0], f"PreArm: {bad[1]}")
        self.core.arm()
        self.armed = True
        self.t_armed = self.t
        self.ground_z = self._est_p[2]
        self.ref_p, self.ref_v, self.ref_yaw = self._est_p, ZERO, self._est_yaw
        self.tasks.clear()
        self._say("Arming motors", SEV_INFO)
        if self.mode == Mode.AUTO:
            self._start_auto()
        return Result(ACCEPTED)

    def _do_disarm(self, text: str | None) -> None:
        self.core.disarm()
        self.armed = False
        self.flying = False
        self.tasks.clear()
        self._yaw_move = None
        self.ref_v = ZERO      # the camera stays off after a landing until the next takeoff's spin-up
        self.ex.disarmed()
        if text:
            self._say(text, SEV_INFO)

    def disarm(self, force: bool = False) -> Result:
        if not self.armed:
            return Result(ACCEPTED)
        if self.flying and not force:
            return Result(DENIED, "Disarm: vehicle in the air (force to disarm)")
        self._do_disarm("Disarming motors")
        return Result(ACCEPTED)

    def takeoff(self, altitude_m: float) -> Result:
        return guided.takeoff(self, altitude_m)

    def land(self) -> Result:
        if self.armed and not self.flying:
            self._do_disarm("Disarming: landed")
            self.mode = Mode.LAND
            return Result(ACCEPTED)
        return self.set_mode(Mode.LAND) if self.armed else Result(ACCEPTED)

    def return_to_launch(self) -> Result:
        return self.set_mode(Mode.RTL)

    def start_mission(self, first: int = 0, last: int = -1) -> Result:
        """MISSION_START: AUTO from item ``first`` (the home entry skipped); ``last`` is not used (the mission
        runs to its end).  Disarmed: AUTO is selected and the mission starts on arming."""
        ex = self.ex
        r = ex.flyable()
        if r:
            return Result(DENIED, f"Mission start: {r}")
        if not 0 <= first < len(ex.items):
            return Result(DENIED, f"Mission start: item {first} not in 0..{len(ex.items) - 1}")
        self.mode = Mode.AUTO
        ex.restart_at(max(first, ex.first_seq()))
        ex.state = MS_NOT_STARTED
        if self.armed:
            self._start_auto()
        return Result(ACCEPTED)

    def set_current(self, seq: int) -> Result:
        ex = self.ex
        if not 0 <= seq < len(ex.items):
            return Result(DENIED, f"Set current: item {seq} not in 0..{len(ex.items) - 1}")
        if seq == 0 and ex.first_seq() == 1:
            seq = 1
        if ex.state == MS_COMPLETE:
            ex.state = MS_PAUSED
        if ex.running:             # in AUTO: fly it now
            self.tasks.clear()
            ex.item_active = None
        ex.restart_at(seq)
        return Result(ACCEPTED)

    def change_speed(self, speed_mps: float) -> Result:
        """DO_CHANGE_SPEED (and DO_REPOSITION's speed): the cruise speed from the next leg on.  Above the
        vehicle's limit it is clamped to NAV_VEL_MAX_XY (accepted, announced); <= 0 is refused; NaN / -1: no
        change."""
        if speed_mps is None or not math.isfinite(speed_mps) or speed_mps == -1:
            return Result(ACCEPTED)        # "no change"
        if speed_mps <= 0:
            return Result(DENIED, f"Speed {speed_mps:g} m/s must be > 0 (-1: unchanged)")
        top = M.speed_limit(self.params)
        if speed_mps > top:
            text = f"Speed {speed_mps:g} m/s above NAV_VEL_MAX_XY {top:g} m/s: clamped to {top:g} m/s"
            self._say(text, SEV_NOTICE)
            self.speed = top
            return Result(ACCEPTED, text)
        self.speed = float(speed_mps)
        return Result(ACCEPTED)

    def reposition(self, ned: tuple, yaw: float | None) -> Result:
        return guided.reposition(self, ned, yaw)

    def set_position_target(self, ned: tuple | None, velocity: tuple | None, yaw: float | None) -> Result:
        return guided.set_position_target(self, ned, velocity, yaw)

    # ---- missions
    def validate_item(self, item: MissionItem) -> MissionResult:
        return M.validate_item(item, self.home, self.params)

    def set_mission(self, items: list[MissionItem], mission_type: int = 0) -> MissionResult:
        """Replace a stored mission as a whole (validated first; the old one stays on any refusal).  Fence
        items (type 1) are enforced as fence zones; rally points (type 2) are stored, not used (RTL goes
        home).  A mission replaced while AUTO flies it is flown from its start."""
        was_running = self.ex.running
        r = self.ex.store(items, mission_type)
        if r.code == M.ACCEPTED and mission_type == 0:
            fast = M.speed_clamps(self.ex.items, self.params)
            if fast:           # once per upload
                top = M.speed_limit(self.params)
                self._say(f"Mission: DO_CHANGE_SPEED {max(v for _, v in fast):g} m/s above NAV_VEL_MAX_XY "
                          f"{top:g} m/s: flown at {top:g} m/s (item{'s' if len(fast) > 1 else ''} "
                          f"{', '.join(str(q) for q, _ in fast)})", SEV_NOTICE)
        if r.code != M.ACCEPTED or mission_type != 0 or not was_running:
            return r
        self.ex.running = False
        self.tasks.clear()
        if self.ex.items and not self.ex.flyable():
            self._start_auto(restart=True)
        else:
            self._enter(Mode.LOITER)
        return r

    def mission(self, mission_type: int = 0) -> list[MissionItem]:
        return self.ex.stored(mission_type)

    # ---- link, parameters
    def gcs_link(self, lost: bool) -> None:
        self.fs.gcs_link(lost)      # acted on at the next update (simulation time)

    def set_params(self, params: NavParams) -> None:
        if not isinstance(params, NavParams):
            raise TypeError("set_params needs a NavParams")
        if self.speed == self.params.wp_speed:
            self.speed = params.wp_speed
        self.params = params
        self.ex.params = params
        self.battery.set_params(params)

    # ================================================================ telemetry
    def landed_state(self) -> LandedState:
        return status.landed_state(self)

    def status(self) -> VehicleStatus:
        return status.build_status(self)

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev
