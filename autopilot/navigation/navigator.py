"""The vehicle's navigator: modes, mission executor, takeoff/landing phases, failsafes, battery.

``Navigator(core, params, home)`` is both the ``VehicleCommands`` the GCS endpoint calls
(``autopilot.vehicle_api``) and the ``Guidance`` the flight core steps every control period
(``update(t, est, landed) -> GuidanceOutput``).  It arms and disarms the core itself, returns ``setpoint=None``
while armed on the ground (idle, rotors at speed) and does its own touchdown detection (``landing`` is always
False).  Simulation time ``t`` from ``update`` is its only clock; commands act from the next update.

Frames: NED (m) from home on the ground, positions of the centre of mass (the CoM rests ~0.19 m above the
ground: ``ground_z`` is the estimate's z when resting, taken at arming); heights are -z; yaw rad (0 north).

What it flies (each a queue of tasks, see ``_Task``):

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
  the commanded collective) is below LAND_DET_THR of hover; then it disarms.

Modes: GUIDED (takeoff, reposition, position/velocity targets), AUTO (the mission), LOITER (hold where it
is), RTL (climb to RTL_ALT if lower, home, land), LAND (here), BRAKE (hard stop, hold).  STABILIZE is refused
(no pilot).  Boot mode LOITER: the hold mode (PX4 HOLD, what MAVSDK expects) and harmless on the ground.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..control.base import Setpoint
from ..core import GuidanceOutput
from ..geodesy import Home
from ..vehicle_api import Event, LandedState, MissionItem, MissionResult, Mode, Result, VehicleStatus
from . import mission as M
from .battery import Battery
from .executor import MS_COMPLETE, MS_NOT_STARTED, MS_PAUSED, MissionExecutor
from .failsafe import FailsafeMonitor, Trigger
from .params import FsAction, NavParams
from .profile import ZERO, Chain, Hold, Leg, Seek, Stop, VelocityTrack, YawMove

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6
EKF_CHECK_PERIOD = 0.1     # s between estimator-health reads
LAND_CLAMP = 0.3           # m: the landing reference stops this far below the resting height
TOUCHDOWN_DESCENT = 0.05   # m: "not descending" over the detection window
_SENSORS = 1 | 2 | 64 | 256     # gyro, accel, optical flow (camera), laser (rangefinder)
_CONTROL = 1024 | 2048 | 4096 | 8192 | 16384 | 32768    # rate, attitude, yaw, z, xy control, motor outputs
_AHRS, _BATTERY, _PREARM = 0x200000, 0x2000000, 0x10000000
_GEOFENCE = 0x100000            # MAV_SYS_STATUS_GEOFENCE: present; enabled with FENCE_ENABLE; healthy unless breached
_EKF_OK_FLAGS = 1 | 2 | 4 | 8 | 32 | 64      # attitude, vel h/v, pos horiz rel, pos vert abs/agl


@dataclass
class _Task:
    kind: str                       # takeoff | goto | hold | land | velocity | track
    target: tuple | None = None     # NED
    yaw: float | None = None        # rad, None keeps the heading
    radius: float = 0.0             # m acceptance (goto)
    duration: float = math.inf      # s (hold)
    seq: int = -1                   # mission item to report reached on completion (goto/land/takeoff)
    accel: float = 0.0              # m/s^2 (hold: stop deceleration; 0 = WPNAV_ACCEL)
    started: bool = False
    t_start: float = 0.0
    phase: str = ""
    ref: object = None
    reached_at: float | None = None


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
        self.tasks: deque[_Task] = deque()
        self.events: list[Event] = []
        self.ex = MissionExecutor(self.home, self.params, lambda ev: self.events.append(ev))
        self.speed = self.params.wp_speed
        self.fs = FailsafeMonitor()
        self._ekf_next = 0.0
        self._ekf_healthy = True
        self._ekf_levelled = True
        self._ekf_reasons: tuple = ()
        self._ekf_flags = _EKF_OK_FLAGS
        self._ekf_var = (0.0,) * 5
        self._camera_off = False
        self._td_t0: float | None = None
        self._td_z0 = 0.0
        self._target_sp: tuple | None = None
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
        """Estimator health from ``core.estimator.status`` (``autopilot.estimation.EstimatorStatus``:
        ``healthy``, ``aligned`` (levelled), ``reasons``, per-source status, ``std()``).  Truth feedback (or an
        estimator without a status): always healthy."""
        est = self._estimator()
        st = getattr(est, "status", None) if est is not None else None
        if callable(st):
            st = st()
        if st is None:
            self._ekf_healthy = self._ekf_levelled = True
            self._ekf_reasons, self._ekf_flags, self._ekf_var = (), _EKF_OK_FLAGS, (0.0,) * 5
            return
        self._ekf_healthy = bool(getattr(st, "healthy", True))
        self._ekf_levelled = bool(getattr(st, "aligned", True))
        self._ekf_reasons = tuple(getattr(st, "reasons", ()))
        flags = 1 if self._ekf_levelled else 0       # attitude
        rng, flow, gnd = (getattr(st, k, None) for k in ("range", "flow", "ground"))
        on_ground = bool(getattr(st, "on_ground", False))
        h_ok = (flow is not None and flow.healthy) or (on_ground and gnd is not None and gnd.healthy)
        v_ok = (rng is not None and rng.healthy) or (on_ground and gnd is not None and gnd.healthy)
        flags |= (2 | 8) if h_ok else 0                  # horizontal velocity, relative position
        flags |= (4 | 32 | 64) if v_ok else 0            # vertical velocity, height (abs, above ground)
        self._ekf_flags = flags
        try:
            sd = st.std()
            ep = est.p
            self._ekf_var = (sd["vel_m_s"] / ep.vel_sd_max, getattr(flow, "test_ratio", 0.0),
                             sd["pos_d_m"] / ep.hgt_sd_max, 0.0, getattr(rng, "test_ratio", 0.0))
        except (AttributeError, KeyError, TypeError, ZeroDivisionError):
            self._ekf_var = (0.0,) * 5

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
        self._check_failsafes()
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
                self._start(task, t)
            out, done = self._step(task, t, tf)
            if not done:
                return out
            if self.tasks and self.tasks[0] is task:
                self.tasks.popleft()
            if not self.armed:
                return None
        return out

    def _refill(self) -> bool:
        """The queue ran dry: the next mission item in AUTO, else hold (flying) or idle (on the ground)."""
        if self.mode == Mode.AUTO and self.ex.running:
            self.ex.item_done()
            tasks = self._next_item_tasks()
            if tasks:
                self.tasks.extend(tasks)
                return True
        if self.flying:
            self.tasks.append(_Task("hold"))
            return True
        return False

    def _start(self, task: _Task, t: float) -> None:
        P = self.params
        k = task.kind
        if task.yaw is not None:
            self._yaw_move = YawMove(t, self.ref_yaw, task.yaw, P.yaw_rate)
        if k == "goto":
            a = self.ref_p
            if task.yaw is None and P.wp_yaw_behavior == 1 and task.target is not None:
                dn, de = task.target[0] - a[0], task.target[1] - a[1]
                if math.hypot(dn, de) > 1.0:
                    self._yaw_move = YawMove(t, self.ref_yaw, math.atan2(de, dn), P.yaw_rate)
            if math.sqrt(sum(x * x for x in self.ref_v)) > 1e-3:
                stop = Stop(t, a, self.ref_v, P.wp_accel)
                leg = Leg(stop.t_end, stop.end, task.target, self.speed, P.wp_speed_up, P.wp_speed_dn, P.wp_accel)
                task.ref = Chain(stop, leg)
            else:
                task.ref = Leg(t, a, task.target, self.speed, P.wp_speed_up, P.wp_speed_dn, P.wp_accel)
        elif k == "hold":
            acc = task.accel or P.wp_accel
            task.ref = Stop(t, self.ref_p, self.ref_v, acc) if any(abs(x) > 1e-3 for x in self.ref_v) \
                else Hold(self.ref_p)
        elif k == "takeoff":
            task.phase = "spinup"
            self._set_camera(True)
        elif k == "land":
            task.phase = "descent"
            task.ref = VelocityTrack(t, self.ref_p, self.ref_v, P.wp_accel_z)
            self._td_t0 = None
        elif k == "velocity":
            task.ref = VelocityTrack(t, self.ref_p, self.ref_v, P.wp_accel)
            task.ref.target = list(task.target)
        elif k == "seek":
            task.ref = Seek(t, self.ref_p, self.ref_v, task.target, self.speed, P.wp_speed_up, P.wp_speed_dn,
                            P.wp_accel)
        elif k == "track":
            task.ref = None

    def _yaw(self, t: float) -> float:
        if self._yaw_move is not None:
            self.ref_yaw = self._yaw_move.at(t)
            if t >= self._yaw_move.t_end:
                self._yaw_move = None
        return self.ref_yaw

    def _emit(self, p, v, a, t: float) -> Setpoint:
        self.ref_p, self.ref_v = p, v
        return Setpoint(position=np.array(p), yaw=self._yaw(t), velocity=np.array(v), acceleration=np.array(a))

    def _step(self, task: _Task, t: float, tf: float | None) -> tuple[Setpoint | None, bool]:
        P = self.params
        k = task.kind
        if k == "takeoff":
            return self._step_takeoff(task, t)
        if k == "land":
            return self._step_land(task, t, tf)
        if k == "track":
            if t - task.t_start > P.guided_timeout:     # setpoints stopped: hold where it is
                task.kind, task.started = "hold", False
                return self._emit(self.ref_p, ZERO, ZERO, t), False
            pos, vel = task.target
            return self._emit(pos, vel, ZERO, t), False
        if k == "velocity" and t - task.t_start > P.guided_timeout:
            task.ref.target = [0.0, 0.0, 0.0]
        p, v, a = task.ref.at(t)
        sp = self._emit(p, v, a, t)
        if k == "goto":
            return sp, self._goto_reached(task, t)
        if k == "hold":
            done = t - task.t_start >= task.duration
            if done and task.seq >= 0:
                self._reached(task.seq)
            return sp, done
        return sp, False

    def _goto_reached(self, task: _Task, t: float) -> bool:
        if t < task.ref.t_end:
            return False
        e = self._est_p
        tg = task.target
        dh = math.hypot(e[0] - tg[0], e[1] - tg[1])
        dv = abs(e[2] - tg[2])
        if dh <= task.radius and dv <= self.params.wp_alt_tol:
            if task.seq >= 0:
                self._reached(task.seq, dh, dv)
            return True
        return False

    def _reached(self, seq: int, dh: float = 0.0, dv: float = 0.0) -> None:
        self.events.append(Event("item_reached", seq=seq))
        self.reach_log.append({"seq": seq, "t": self.t, "error_m": dh, "vertical_error_m": dv})

    def _step_takeoff(self, task: _Task, t: float) -> tuple[Setpoint | None, bool]:
        P = self.params
        if task.phase == "spinup":
            if t < self.t_armed + P.takeoff_spinup:
                return None, False
            task.phase = "boost"
            self.flying = True
            e = self._est_p
            self.ref_p = (e[0], e[1], self.ground_z)
            self.ref_yaw = self._est_yaw
            task.ref = Leg(t, self.ref_p, (e[0], e[1], task.target[2]), 1.0, P.takeoff_speed, P.wp_speed_dn,
                           P.takeoff_accel)
            self._say(f"Takeoff to {-task.target[2]:.1f} m", SEV_INFO)
        p, v, a = task.ref.at(t)
        e = self._est_p
        if task.phase == "boost":
            if self._height() >= P.boost_height:
                task.phase = "climb"
                task.target = (e[0], e[1], task.target[2])
            else:    # horizontal position loop released: the setpoint follows the estimate
                return self._emit((e[0], e[1], p[2]), (0.0, 0.0, v[2]), (0.0, 0.0, a[2]), t), False
        tg = task.target
        sp = self._emit((tg[0], tg[1], p[2]), (0.0, 0.0, v[2]), (0.0, 0.0, a[2]), t)
        if t >= task.ref.t_end and abs(e[2] - tg[2]) <= P.wp_alt_tol:
            if task.seq >= 0:
                self._reached(task.seq, math.hypot(e[0] - tg[0], e[1] - tg[1]), abs(e[2] - tg[2]))
            return sp, True
        return sp, False

    def _step_land(self, task: _Task, t: float, tf: float | None) -> tuple[Setpoint | None, bool]:
        P = self.params
        ref: VelocityTrack = task.ref
        h_ref = self.ground_z - ref.p[2]
        if h_ref > P.land_final_height:
            vz = min(P.land_speed_high,
                     math.sqrt(P.land_speed ** 2 + 2.0 * P.wp_accel_z * 0.8 * (h_ref - P.land_final_height)))
        else:
            vz = P.land_speed
            task.phase = "final"
        ref.target = [0.0, 0.0, vz]
        p, v, a = ref.at(t)
        if p[2] > self.ground_z + LAND_CLAMP:
            ref.p[2] = self.ground_z + LAND_CLAMP
            p = (p[0], p[1], ref.p[2])
        if not self._camera_off and self._height() < P.land_cam_off_height:
            self._set_camera(False)
        sp = self._emit(p, v, a, t)
        # touchdown detection on the estimate
        e = self._est_p
        ok = (task.phase == "final" and abs(self._est_v[2]) < P.land_detect_vz
              and (tf is None or tf < P.land_detect_thrust))
        if not ok:
            self._td_t0 = None
            return sp, False
        if self._td_t0 is None or e[2] > self._td_z0 + TOUCHDOWN_DESCENT:
            self._td_t0, self._td_z0 = t, e[2]
            return sp, False
        if t - self._td_t0 < P.land_detect_time:
            return sp, False
        seq = task.seq
        self._touchdown()
        if seq >= 0:
            self._reached(seq, 0.0, 0.0)
        return None, True

    def _touchdown(self) -> None:
        self._say("Landed: touchdown detected, disarming", SEV_INFO)
        self.ground_z = self._est_p[2]
        self._do_disarm(None)

    # ================================================================ mission executor
    def _next_item_tasks(self) -> list[_Task]:
        for _ in range(len(self.ex.items) + 1):
            it = self.ex.next_nav_item(self._set_speed, self._reached)
            if it is None:
                return []
            tasks = self._nav_tasks(it)
            if tasks:
                return tasks
            self.ex.item_done()       # nothing to fly (e.g. a landing item while on the ground)
        return []

    def _set_speed(self, v: float) -> None:
        self.speed = v

    def _nav_tasks(self, it: MissionItem) -> list[_Task]:
        P = self.params
        cmd, seq = it.command, it.seq
        here = (self.ref_p[0], self.ref_p[1])
        if cmd == M.NAV_RETURN_TO_LAUNCH:
            if not self.flying:
                self._reached(seq)
                return []
            return self._rtl_tasks(seq)
        if cmd == M.NAV_LAND:
            if not self.flying:
                self._reached(seq)
                return []
            tasks = []
            if it.frame == M.LOCAL_NED or it.x != 0 or it.y != 0:
                n, e, _ = M.item_position(it, self.home, here)
                tasks.append(_Task("goto", (n, e, self.ref_p[2]), radius=P.wp_radius))
            return tasks + [_Task("land", seq=seq)]
        if cmd == M.NAV_DELAY:        # hold where it is for p1 s (on the ground: nothing to wait for)
            if not self.flying or it.param1 <= 0:
                self._reached(seq)
                return []
            return [_Task("hold", duration=float(it.param1), seq=seq)]
        h = M.item_height(it, self.home)
        if cmd == M.NAV_TAKEOFF:
            tgt = (here[0], here[1], -h)
            if not self.flying:
                return [_Task("takeoff", tgt, seq=seq)]
            return [_Task("goto", tgt, radius=P.wp_radius, seq=seq)]
        n, e, d = M.item_position(it, self.home, here)
        tasks = []
        if not self.flying:       # no NAV_TAKEOFF first: take off to this waypoint's height, then go
            tasks.append(_Task("takeoff", (here[0], here[1], d)))
        yaw = math.radians(it.param4) if math.isfinite(it.param4) and cmd == M.NAV_WAYPOINT else None
        radius = it.param2 if cmd == M.NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 0 \
            else P.wp_radius
        tasks.append(_Task("goto", (n, e, d), yaw=yaw, radius=radius, seq=seq))
        hold = it.param1 if math.isfinite(it.param1) and it.param1 > 0 else 0.0
        if hold > 0:
            tasks.append(_Task("hold", duration=hold))
        return tasks

    def _rtl_tasks(self, seq: int = -1) -> list[_Task]:
        P = self.params
        z = self.ref_p[2]
        tasks = []
        if P.rtl_alt > 0 and -z < P.rtl_alt:
            z = -P.rtl_alt
            tasks.append(_Task("goto", (self.ref_p[0], self.ref_p[1], z), radius=max(P.wp_radius, 1.0)))
        tasks.append(_Task("goto", (0.0, 0.0, z), radius=P.wp_radius))
        tasks.append(_Task("land", seq=seq))
        return tasks

    def _start_auto(self, restart: bool = False) -> None:
        self.tasks.clear()
        self.ex.start(restart)
        self.speed = self.params.wp_speed

    # ================================================================ modes
    def _enter(self, mode: Mode) -> None:
        """Switch mode (checks done by the caller) and replace what the vehicle does."""
        prev = self.mode
        self.mode = mode
        if prev == Mode.AUTO and mode != Mode.AUTO:
            self.ex.pause()
        if not self.armed:
            return
        if not self.flying:
            self.tasks.clear()
            if mode == Mode.AUTO:
                self._start_auto()
            elif mode in (Mode.LAND, Mode.RTL):
                self._do_disarm("Disarming: landed")
            return
        self.tasks.clear()
        if mode == Mode.AUTO:
            self._start_auto()
        elif mode == Mode.RTL:
            self.speed = self.params.rtl_speed or self.params.wp_speed
            self.tasks.extend(self._rtl_tasks())
        elif mode == Mode.LAND:
            self.tasks.append(_Task("land"))
        elif mode == Mode.BRAKE:
            self.tasks.append(_Task("hold", accel=self.params.brake_accel))
        else:       # GUIDED, LOITER: stop and hold where it is
            self.tasks.append(_Task("hold"))

    def set_mode(self, mode: Mode) -> Result:
        try:
            mode = Mode(int(mode))
        except ValueError:
            return Result(UNSUPPORTED, f"Mode {mode} unknown")
        if mode == Mode.STABILIZE:
            return Result(DENIED, "Mode STABILIZE needs a pilot: not available")
        if mode == Mode.AUTO:
            r = self.ex.flyable()
            if r:
                return Result(DENIED, f"Mode AUTO: {r}")
        if mode == self.mode and not (mode == Mode.AUTO and not self.ex.running and self.armed):
            return Result(ACCEPTED)
        self._enter(mode)
        return Result(ACCEPTED)

    # ================================================================ commands
    def _prearm(self) -> tuple[int, str] | None:
        """(code, reason) of the first failed pre-arm check, None if all pass."""
        P = self.params
        if self.mode in (Mode.RTL, Mode.LAND, Mode.BRAKE):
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
        P = self.params
        h = altitude_m if (altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0) \
            else P.takeoff_alt
        if not self.armed:
            return Result(DENIED, "Takeoff: arm first")
        if self.flying:
            return Result(DENIED, "Takeoff: already flying")
        if self.mode in (Mode.RTL, Mode.LAND):
            return Result(DENIED, f"Takeoff: not in mode {self.mode.name} (use GUIDED)")
        if P.fence_enable and h > P.fence_alt_max:
            return Result(DENIED, f"Takeoff: {h:g} m above FENCE_ALT_MAX {P.fence_alt_max:g} m")
        if self.mode != Mode.GUIDED:
            self._enter(Mode.GUIDED)
        self.tasks.clear()
        self.tasks.append(_Task("takeoff", (self.ref_p[0], self.ref_p[1], -h)))
        return Result(ACCEPTED)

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
        if speed_mps is None or not math.isfinite(speed_mps) or speed_mps == -1:
            return Result(ACCEPTED)        # "no change"
        if not 0 < speed_mps <= M.MAX_SPEED:
            return Result(DENIED, f"Speed {speed_mps:g} m/s outside (0, {M.MAX_SPEED:g}]")
        self.speed = float(speed_mps)      # from the next leg on
        return Result(ACCEPTED)

    def _fence_check_target(self, ned) -> str:
        P = self.params
        if not P.fence_enable:
            return ""
        if -ned[2] > P.fence_alt_max:
            return f"{-ned[2]:.1f} m above FENCE_ALT_MAX {P.fence_alt_max:g} m"
        r = math.hypot(ned[0], ned[1])
        if r > P.fence_radius:
            return f"{r:.0f} m from home, beyond FENCE_RADIUS {P.fence_radius:g} m"
        return self.ex.fence.breach(ned[0], ned[1])

    def _target_from(self, ned) -> tuple:
        base = self.tasks[0].target if self.tasks and self.tasks[0].kind == "goto" else self.ref_p
        return tuple(float(ned[i]) if ned[i] is not None and math.isfinite(ned[i]) else float(base[i])
                     for i in range(3))

    def reposition(self, ned: tuple, yaw: float | None) -> Result:
        if not self.flying or not self.armed:
            return Result(TEMP_REJECTED, "Reposition: not flying (take off first)")
        tgt = self._target_from(ned)
        bad = self._fence_check_target(tgt)
        if bad:
            return Result(DENIED, f"Reposition: {bad}")
        if tgt[2] > self.ground_z - 0.2:
            return Result(DENIED, "Reposition: target at or below the ground")
        yaw = yaw if yaw is not None and math.isfinite(yaw) else None
        self._enter_guided_task(_Task("goto", tgt, yaw=yaw, radius=self.params.wp_radius))
        return Result(ACCEPTED)

    def _enter_guided_task(self, task: _Task) -> None:
        if self.mode != Mode.GUIDED:
            self._enter(Mode.GUIDED)
        self.tasks.clear()
        self.tasks.append(task)

    def set_position_target(self, ned: tuple | None, velocity: tuple | None, yaw: float | None) -> Result:
        if self.mode != Mode.GUIDED:
            return Result(DENIED, "Position target: only in GUIDED")
        if not self.flying or not self.armed:
            return Result(TEMP_REJECTED, "Position target: not flying (take off first)")
        yaw = yaw if yaw is not None and math.isfinite(yaw) else None
        has_p = ned is not None and any(c is not None and math.isfinite(c) for c in ned)
        has_v = velocity is not None and all(c is not None and math.isfinite(c) for c in velocity)
        head = self.tasks[0] if self.tasks else None
        if has_p and not has_v:
            tgt = self._target_from(ned)
            bad = self._fence_check_target(tgt)
            if bad:
                return Result(DENIED, f"Position target: {bad}")
            if head is not None and head.kind == "seek" and head.started:
                head.target = tgt              # streamed targets: retarget smoothly, whatever the velocity
                head.ref.set_target(tgt)
                if yaw is not None:
                    self._yaw_move = YawMove(self.t, self.ref_yaw, yaw, self.params.yaw_rate)
                return Result(ACCEPTED)
            self.tasks.clear()
            self.tasks.append(_Task("seek", tgt, yaw=yaw))
            return Result(ACCEPTED)
        if not has_v:
            return Result(DENIED, "Position target: neither a position nor a velocity")
        P = self.params
        vel = [float(c) for c in velocity]
        vh = math.hypot(vel[0], vel[1])
        if vh > self.speed:
            vel[0], vel[1] = vel[0] * self.speed / vh, vel[1] * self.speed / vh
        vel[2] = min(max(vel[2], -P.wp_speed_up), P.wp_speed_dn)
        if has_p:
            tgt = self._target_from(ned)
            bad = self._fence_check_target(tgt)
            if bad:
                return Result(DENIED, f"Position target: {bad}")
            task = _Task("track", (tgt, tuple(vel)), yaw=yaw)
        else:
            if head is not None and head.kind == "velocity":
                head.target, head.t_start = tuple(vel), self.t
                head.ref.target = list(vel)
                if yaw is not None:
                    self._yaw_move = YawMove(self.t, self.ref_yaw, yaw, P.yaw_rate)
                return Result(ACCEPTED)
            task = _Task("velocity", tuple(vel), yaw=yaw)
        self.tasks.clear()
        self.tasks.append(task)
        return Result(ACCEPTED)

    # ---- missions
    def validate_item(self, item: MissionItem) -> MissionResult:
        return M.validate_item(item, self.home, self.params)

    def set_mission(self, items: list[MissionItem], mission_type: int = 0) -> MissionResult:
        """Replace a stored mission as a whole (validated first; the old one stays on any refusal).  Fence
        items (type 1) are enforced as fence zones; rally points (type 2) are stored, not used (RTL goes
        home).  A mission replaced while AUTO flies it is flown from its start."""
        was_running = self.ex.running
        r = self.ex.store(items, mission_type)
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

    # ================================================================ failsafes
    def _check_failsafes(self) -> None:
        for ev in self.fs.check(self.t, self.params, self.battery.remaining_pct(), self._ekf_healthy,
                                self._ekf_reasons, self.flying, self._est_p, self.ex.fence):
            if isinstance(ev, Trigger):
                self._failsafe(ev.key, ev.cause, ev.action)
            elif ev.text:
                self._say(ev.text, SEV_NOTICE)

    def _failsafe(self, key: str, cause: str, action: FsAction) -> None:
        """Announce and act.  An estimator failsafe whose action is RTL lands instead (returning needs a
        good position estimate)."""
        if not self.flying:
            if self.armed and action != FsAction.NONE:
                self._say(f"Failsafe: {cause}: disarming on the ground", SEV_CRITICAL)
                self._do_disarm(None)
            else:
                self._say(f"Failsafe: {cause}", SEV_WARNING)
            return
        if action == FsAction.NONE:
            self._say(f"Failsafe: {cause}: no action (disabled)", SEV_WARNING)
        elif action == FsAction.CONTINUE and self.mode == Mode.AUTO:
            self._say(f"Failsafe: {cause}: continuing mission", SEV_WARNING)
        elif action == FsAction.LAND or (key == "ekf" and action != FsAction.CONTINUE):
            if self.mode != Mode.LAND:
                self._enter(Mode.LAND)
            self._say(f"Failsafe: {cause}: landing", SEV_CRITICAL)
        else:     # RTL, or CONTINUE outside AUTO
            if self.mode not in (Mode.RTL, Mode.LAND):
                self._enter(Mode.RTL)
            self._say(f"Failsafe: {cause}: returning to launch", SEV_CRITICAL)

    # ================================================================ telemetry
    def landed_state(self) -> LandedState:
        if not self.armed:
            return LandedState.ON_GROUND
        head = self.tasks[0] if self.tasks else None
        if head is not None and head.kind == "takeoff":
            return LandedState.TAKEOFF
        if head is not None and head.kind == "land":
            return LandedState.LANDING
        return LandedState.IN_AIR if self.flying else LandedState.ON_GROUND

    def status(self) -> VehicleStatus:
        e = self._est_p
        tgt = self._target_sp
        head = self.tasks[0] if self.tasks else None
        goal = head.target if head is not None and head.kind in ("goto", "takeoff", "seek") else tgt
        if goal is not None:
            dn, de = goal[0] - e[0], goal[1] - e[1]
            dist, bearing = math.hypot(dn, de), math.atan2(de, dn)
        else:
            dist, bearing = 0.0, 0.0
        healthy = self._ekf_healthy
        bat = self.battery
        present = _SENSORS | _CONTROL | _AHRS | _BATTERY | _PREARM | _GEOFENCE
        enabled = present if self.params.fence_enable else present & ~_GEOFENCE
        ok = self._prearm() is None
        health = (_SENSORS if healthy else 0) | _CONTROL | (_AHRS if healthy else 0) | (
            _BATTERY if bat.remaining_pct() >= self.params.batt_low_pct else 0) | (_PREARM if ok else 0) | (
            0 if self.fs.fence_breached else _GEOFENCE)
        return VehicleStatus(
            t_us=int(round(self.t * 1e6)), armed=self.armed, mode=self.mode, landed_state=self.landed_state(),
            position_ned=e, velocity_ned=self._est_v, attitude_q=self._est_q, rates_frd=self._est_w,
            target_ned=tgt, wp_distance_m=dist, target_bearing_rad=bearing,
            mission_seq=max(self.ex.seq, 0), mission_count=len(self.ex.items), mission_state=self.ex.state,
            battery_remaining_pct=bat.remaining_pct(), battery_voltage_v=bat.voltage_v,
            battery_current_a=bat.current_a, battery_consumed_wh=bat.consumed_wh,
            ekf_healthy=healthy, ekf_flags=self._ekf_flags, ekf_variances=self._ekf_var,
            sensors_present=present, sensors_enabled=enabled, sensors_health=health,
            prearm_ok=ok, failsafe=self.fs.active, speed_mps=self.speed,
            extra={"home": self.home, "battery_power_w": bat.power_w, "battery_consumed_mah": bat.consumed_mah,
                   "camera_enabled": not self._camera_off})

    def drain_events(self) -> list[Event]:
        ev, self.events = self.events, []
        return ev

