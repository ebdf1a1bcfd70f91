"""The plant side of a flight, shared by both shells, and the fast in-process shell.

``PlantSide`` is everything the simulator does per control tick: sample the sensors and the ground truth at
the tick's state, hold the command, step the physics (``PHYSICS_RATE``, 1000 Hz, fixed-step RK4) to the next
tick, log, and check that the flight is still a flight (tilt, divergence, limit cycles).  Two shells drive it:

- ``InProcessRunner`` (here) steps the flight core (``autopilot.core.FlightCore``) directly, no sockets;
- the sitl process (``sitl.hil``) exchanges the same samples and commands with the autopilot process over the
  lockstep MAVLink link (``autopilot.mavlink_hil``).

Per tick k (t_k = k / CONTROL_RATE), in this order in both shells:

    t_us, samples, truth = side.observe()        # state x_k, sensors at x_k (IMU first), truth; logs x_k, u_k
    ... the core computes the command from (samples, truth) ...
    side.advance()                                # physics x_k -> x_{k+1} with the command held since t_k
    side.command(controls, armed)                 # the core's command from tick k: acts from t_{k+1}
    side.record(setpoint, est, saturated)         # what the core flew at tick k; stability checks

(the sitl process pipelines this: it observes tick k+1 before command k arrives, ``sitl.hil``; the log is
the same, ``advance`` logging the command held from t_k).

The command computed from tick k's samples acts from t_{k+1} (one control period of computation delay, as on
a real flight computer): that is what lets the two-process shell step the plant while the autopilot computes.
Commands cross the HIL channel encoding (``autopilot.actuators`` -> ``sitl.actuators``) in both shells, and the
setpoints logged are rounded through float32 (the link's precision), so both shells log bit-identical flights.
Simulation time is the only clock (the wall time measured is reported, never used).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot.actuators import COLL_MAX, COLL_MIN, CYC_MAX, DIFF_MAX
from autopilot.control.base import Controller, Setpoint
from autopilot.core import CONTROL_PERIOD_US, CONTROL_RATE, FlightCore, TrajectoryGuidance
from autopilot.hil_link import initial_condition

from . import actuators as _act
from . import model
from .actuators import decode_controls
from .environment import WindField
from .params import EnvironmentParams, VehicleParams
from .plant import Plant, quat_to_euler
from .sensors import truth_sample

PHYSICS_RATE = 1000
assert PHYSICS_RATE % CONTROL_RATE == 0

MAX_TILT_STABLE = math.radians(75.0)   # beyond this the run is declared unstable (diverged)
MAX_ERROR_STABLE = 50.0                # m from the reference
CHATTER_WINDOW_S = 1.0                 # s: more than ...
MAX_CHATTER_JUMPS = 10                 # ... command jumps of over half an actuator's range in such a window
                                       # is a limit cycle (a saturated, bang-bang oscillation), not flight


@dataclass
class FlightLog:
    t: np.ndarray                 # s, control instants
    state: np.ndarray             # (n, model.NX) plant state at those instants
    ref: np.ndarray               # (n, 4) reference position NED + yaw (float32-rounded, as on the link)
    u: np.ndarray                 # (n, 4) commands applied [theta_s0, theta_lc, theta_ls, theta_a0] rad
    saturated: np.ndarray         # (n,) any allocation channel at a limit
    wind: np.ndarray              # (n, 3) NED air velocity at the vehicle
    stable: bool = True
    reason: str = ""
    est: np.ndarray | None = None  # (n, 10) the core's state estimate: position NED, velocity NED, quaternion
    wall_time_s: float = 0.0


ReferenceFn = Callable[[float], Setpoint]
__all__ = ["FlightLog", "InProcessRunner", "PlantSide", "PHYSICS_RATE", "truth_sample"]


def _f32(v) -> float:
    return float(np.float32(v))


# the HIL channel encoding (autopilot.actuators.encode_controls -> sitl.actuators.decode_controls) fused for
# the in-process shell: the same float64 operations and the same float32 rounding, so both shells apply
# bit-identical commands (tests/test_shells.py); the two modules' constants are checked to agree here
assert (COLL_MIN, COLL_MAX, CYC_MAX, DIFF_MAX) == (_act.COLL_MIN, _act.COLL_MAX, _act.CYC_MAX, _act.DIFF_MAX)
_CH_CENTRE = np.array(_act._CENTRE)
_CH_HALF = np.array(_act._HALF)


@njit(cache=True)
def _through_channels(u, armed, idle_collective, centre, half, out):
    if not armed:
        out[0], out[1], out[2], out[3] = idle_collective, 0.0, 0.0, 0.0
        return
    for i in range(4):
        c = (u[i] - centre[i]) / half[i]
        c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
        c = np.float64(np.float32(c))            # the link's float32 control
        if not np.isfinite(c):
            c = 0.0
        c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
        out[i] = centre[i] + c * half[i]


@njit(cache=True)
def _record_kernel(X, REF, U, JUMP, EST, sp_last, has_sp, s0, s1, s2, s3, i, ip, iold, k, half, has_est,
                   p, v, q, out):
    """One tick's log and checks: the setpoint (float32-rounded, or the last one held), the estimate, then
    out = [finite, tilt, position error]; returns the change of the command-jump count in the window."""
    if has_sp:
        sp_last[0], sp_last[1] = np.float64(np.float32(s0)), np.float64(np.float32(s1))
        sp_last[2], sp_last[3] = np.float64(np.float32(s2)), np.float64(np.float32(s3))
    for j in range(4):
        REF[i, j] = sp_last[j]
    if has_est:
        for j in range(3):
            EST[i, j] = p[j]
            EST[i, 3 + j] = v[j]
        for j in range(4):
            EST[i, 6 + j] = q[j]
    finite = 1.0
    for j in range(X.shape[1]):
        if not np.isfinite(X[i, j]):
            finite = 0.0
    c = 1.0 - 2.0 * (X[i, 4] * X[i, 4] + X[i, 5] * X[i, 5])
    c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
    out[0] = finite
    out[1] = np.arccos(c)
    out[2] = np.sqrt((X[i, 0] - sp_last[0]) ** 2 + (X[i, 1] - sp_last[1]) ** 2 + (X[i, 2] - sp_last[2]) ** 2)
    jump = False
    if k > 0:
        for j in range(4):
            if abs(U[i, j] - U[ip, j]) > half[j]:
                jump = True
    old = 0
    if iold >= 0:
        old = 1 if JUMP[iold] else 0
    JUMP[i] = jump
    return (1 if jump else 0) - old


_NO_EST = np.zeros(4)


class PlantSide:
    """Plant + sensors + truth + held command + log + stability checks, stepped once per control tick."""

    def __init__(self, vehicle: VehicleParams, env: EnvironmentParams, seed: int = 0,
                 wind: WindField | None = None, sensors=None, u0=None):
        self.vehicle, self.env, self.seed = vehicle, env, seed
        self.wind = WindField.from_params(env, seed) if wind is None else wind
        self.plant = Plant(vehicle, env, self.wind)
        self.sensors = sensors
        self.idle_collective = vehicle.collective_min
        self.idle_u = np.array([vehicle.collective_min, 0.0, 0.0, 0.0])
        self.u0 = self.idle_u.copy() if u0 is None else np.asarray(u0, dtype=float).copy()
        self.sub = PHYSICS_RATE // CONTROL_RATE
        self.dt = 1.0 / PHYSICS_RATE
        self._half_range = 0.5 * np.array([vehicle.collective_max - vehicle.collective_min,
                                           2 * vehicle.cyclic_max, 2 * vehicle.cyclic_max,
                                           vehicle.collective_max - vehicle.collective_min])
        self.k = -1
        self.stable, self.reason = True, ""      # a run that never started (no autopilot) ended "stable"
        self._chk = np.zeros(3)
        self._nwin = int(CHATTER_WINDOW_S * CONTROL_RATE)
        self._w = None
        self.want_truth = True      # False: observe() returns truth None (an in-process core on its estimate)
        self.faults = None          # sitl.faults.FaultInjector or None (no faults: the code paths of before)

    RING = 1024   # ticks kept with keep=False (> the chatter window)

    # ---- lifecycle
    def start(self, x0: np.ndarray, duration: float | None, keep: bool = True) -> None:
        """Begin a flight at state ``x0``; ``duration`` (s) sizes the log (None: unbounded).  ``keep=False``
        keeps only the last ``RING`` ticks (a ring: for endless runs, whose record is the tlog)."""
        self.n_ctrl = None if duration is None else int(round(duration * CONTROL_RATE))
        self.ring = not keep
        cap = self.RING if self.ring else ((self.n_ctrl + 1) if self.n_ctrl is not None else 4096)
        self._alloc(cap)
        self.x = np.array(x0, dtype=float)
        self._bufs = (np.empty_like(self.x), np.empty_like(self.x))
        self.u_applied = self.u0.copy()
        self._u_next = np.empty(4)
        _, _, yaw0 = quat_to_euler(self.x[3:7])
        self.sp_last = np.array([_f32(self.x[0]), _f32(self.x[1]), _f32(self.x[2]), _f32(yaw0)])
        self.on_ground0 = bool(self.x[2] > -self.vehicle.leg_z - 0.05)
        self.stable, self.reason = True, ""
        self.done = False
        self._plant_error = ""
        self._n_jumps = 0
        self.k = -1
        self.n = 0
        self._wall0 = time.perf_counter()

    def _alloc(self, cap: int) -> None:
        self.T = np.empty(cap)
        self.X = np.empty((cap, model.NX))
        self.REF = np.empty((cap, 4))
        self.U = np.empty((cap, 4))
        self.EST = np.full((cap, 10), np.nan)
        self.SAT = np.zeros(cap, dtype=bool)
        self.W = np.empty((cap, 3))
        self.JUMP = np.zeros(cap, dtype=bool)

    def _grow(self) -> None:
        old = (self.T, self.X, self.REF, self.U, self.EST, self.SAT, self.W, self.JUMP)
        self._alloc(2 * len(self.T))
        for new, o in zip((self.T, self.X, self.REF, self.U, self.EST, self.SAT, self.W, self.JUMP), old,
                          strict=True):
            new[:len(o)] = o

    @property
    def t_us(self) -> int:
        return self.k * CONTROL_PERIOD_US

    @property
    def last_tick(self) -> bool:
        """The last observed tick is the run's last."""
        return self.n_ctrl is not None and self.k >= self.n_ctrl

    @property
    def plant_failed(self) -> bool:
        return bool(self._plant_error)

    # ---- per tick
    def observe(self):
        """Tick k: -> (t_us, samples arriving at t_k, truth at x_k).  Logs x_k (``advance`` logs the command
        held from t_k: the pipelined sitl process observes tick k+1 before command k has arrived)."""
        self.k += 1
        k = self.k
        if self.ring:
            i = k % self.RING
        else:
            i = k
            if k >= len(self.T):
                self._grow()
        self.i = i
        t_us = k * CONTROL_PERIOD_US
        t = k * (self.sub * self.dt)
        x = self.x
        self.T[i] = t
        self.X[i] = x
        self._w = w = self.plant.wind_at(t, x)     # the wind at (t_k, x_k): logged, sensed, and the first
        self.W[i] = w                               # physics step's
        self.n = min(k + 1, len(self.T)) if self.ring else k + 1
        faults = self.faults
        if faults is not None:
            faults.before_tick(k, self.plant, x)        # rotor sag, servo faults (sitl.faults)
        samples = self.sensors.sample(k, t_us, x, self.plant, w) if self.sensors is not None else ()
        if faults is not None:
            samples = faults.apply_samples(k, samples)
        return t_us, samples, (truth_sample(t_us, x) if self.want_truth else None)

    def advance(self) -> None:
        """Physics x_k -> x_{k+1} with the command held since t_k.  A plant failure ends the run after tick k
        is recorded (``record`` reports it).  Logs the command held over [t_k, t_{k+1})."""
        u = self.u_applied
        self.U[self.i] = u
        if self._plant_error:
            return
        dt = self.dt
        t = self.k * (self.sub * dt)
        x = self.x
        plant = self.plant
        consts, aux, bufs = plant.consts, plant._aux, self._bufs
        w = self._w
        servo_faults = self.faults is not None and self.faults.actuators_active
        for j in range(self.sub):      # Plant.step, with the wind at t_k already evaluated by observe()
            tj = t + j * dt
            if j:
                w = plant.wind_at(tj, x)
            xnew = bufs[j % 2]
            if model.rk4_step(x, u, w, plant.density(x), dt, consts, xnew, aux) != 0.0:
                self._plant_error = f"rotor inflow did not converge at t = {tj:.4f} s"
                return
            if not math.isfinite(xnew[0] + xnew[2] + xnew[7] + xnew[10] + xnew[13]):
                self._plant_error = f"plant state became non-finite at t = {tj:.4f} s"
                return
            if servo_faults:
                self.faults.after_substep(x, xnew, dt)
            x = xnew
        self.x = x.copy()

    def command(self, controls, armed: bool) -> None:
        """The core's command from tick k (16 HIL controls, armed flag): it acts from t_{k+1}."""
        decode_controls(controls, armed, self.idle_collective, self._u_next)
        self.u_applied, self._u_next = self._u_next, self.u_applied

    def inject(self, unit: int, ftype: int, instance: int, tick: int) -> str:
        """A MAV_CMD_INJECT_FAILURE (FAILURE_UNIT, FAILURE_TYPE, instance) applied from control tick ``tick``
        (``sitl.faults``); raises ``sitl.faults.FaultError`` for a pair that is not simulated."""
        if self.faults is None:
            from .faults import FaultInjector

            self.faults = FaultInjector((), self.seed, getattr(self.sensors, "params", None))
        return self.faults.inject_mavlink(unit, ftype, instance, tick)

    def command_u(self, u, armed: bool) -> None:
        """``command`` for the in-process shell: the core's u (rad) through the HIL channel encoding and
        decoding in one kernel (bit for bit what the link delivers)."""
        _through_channels(u, armed, self.idle_collective, _CH_CENTRE, _CH_HALF, self._u_next)
        self.u_applied, self._u_next = self._u_next, self.u_applied

    def record(self, setpoint, est=None, saturated: bool = False, tick: int | None = None) -> bool:
        """What the core flew at tick ``tick`` (default: the last observed one): ``setpoint`` (n, e, d, yaw) or
        None (idle: the last one is held), ``est`` the estimate (position, velocity, quaternion) or None.  Runs
        the stability checks; returns False once the run ends (diverged, limit cycle, plant failure, or the
        last tick), and then drops any tick observed after it (the sitl process observes tick k+1 before tick
        k's command arrives)."""
        k = self.k if tick is None else tick
        cap = len(self.T)
        i = k % cap if self.ring else k
        nwin = self._nwin
        if setpoint is None:
            has_sp, s0 = False, (0.0, 0.0, 0.0, 0.0)
        else:
            has_sp, s0 = True, setpoint
        if est is None:
            has_est, e = False, (_NO_EST, _NO_EST, _NO_EST)
        else:
            has_est, e = True, est
        chk = self._chk
        self._n_jumps += _record_kernel(self.X, self.REF, self.U, self.JUMP, self.EST, self.sp_last, has_sp,
                                        float(s0[0]), float(s0[1]), float(s0[2]), float(s0[3]), i, (k - 1) % cap,
                                        (k - nwin) % cap if k >= nwin else -1, k, self._half_range, has_est,
                                        e[0], e[1], e[2], chk)
        self.SAT[i] = saturated
        if self.stable:
            self._check(k, i, chk)
        if not self.stable or (self.n_ctrl is not None and k >= self.n_ctrl):
            self.done = True
            self.forget_after(k)     # a tick observed ahead
        return not self.done

    def _check(self, k: int, i: int, chk) -> None:
        t = self.T[i]
        if chk[0] == 0.0:
            self.stable, self.reason = False, f"non-finite state at t = {t:.2f} s"
        elif chk[1] > MAX_TILT_STABLE:
            self.stable, self.reason = False, f"tilt {math.degrees(chk[1]):.0f} deg at t = {t:.2f} s (diverged)"
        elif chk[2] > MAX_ERROR_STABLE:
            self.stable, self.reason = False, f"position error {chk[2]:.0f} m at t = {t:.2f} s (diverged)"
        elif self._n_jumps > MAX_CHATTER_JUMPS:
            self.stable, self.reason = False, (
                f"limit cycle: {self._n_jumps} actuator commands jumped by over half their range in the "
                f"{CHATTER_WINDOW_S:g} s before t = {t:.2f} s (saturated oscillation)")
        elif self._plant_error:
            self.stable, self.reason = False, self._plant_error

    def forget_after(self, k: int) -> None:
        """Drop the ticks observed after tick ``k`` (the last recorded one): the log ends at tick k."""
        if k < self.k:
            self.k = k
            cap = len(self.T)
            self.n = max(0, min(k + 1, cap) if self.ring else k + 1)

    def finish(self) -> FlightLog:
        """The flight log (with ``keep=False``: only the last ticks, oldest first)."""
        n = self.n
        if self.ring and self.k + 1 > self.RING:
            order = np.roll(np.arange(self.RING), -((self.k + 1) % self.RING))
            for name in ("T", "X", "REF", "U", "SAT", "W", "EST"):
                setattr(self, name, getattr(self, name)[order])
        return FlightLog(t=self.T[:n].copy(), state=self.X[:n].copy(), ref=self.REF[:n].copy(),
                         u=self.U[:n].copy(), saturated=self.SAT[:n].copy(), wind=self.W[:n].copy(),
                         est=self.EST[:n].copy(), stable=self.stable, reason=self.reason,
                         wall_time_s=time.perf_counter() - self._wall0)


def _inject_requests(side: PlantSide, requests: list) -> None:
    from .faults import FaultError

    for unit, ftype, instance in requests:
        try:
            side.inject(unit, ftype, instance, side.k + 2)
        except FaultError:
            pass             # not simulated: the autopilot has already answered (its table is the same)
    requests.clear()


class InProcessRunner:
    """The in-process shell: ``PlantSide`` + the flight core, wired directly (no sockets).

    The core is reset from the first truth sample (``autopilot.hil_link.initial_condition``, as the autopilot
    process does) and armed; ``u0`` is the command held during the first period (trim for a hover start, idle
    for a ground start).  Same seed, same flight, bit for bit, as the two-process shell.
    """

    def __init__(self, vehicle: VehicleParams, env: EnvironmentParams, core: FlightCore, seed: int = 0,
                 wind: WindField | None = None, sensors=None, u0=None):
        self.side = PlantSide(vehicle, env, seed, wind, sensors, u0)
        self.vehicle, self.env, self.seed = vehicle, env, seed
        self.wind, self.plant, self.sensors = self.side.wind, self.side.plant, sensors
        self.core = core
        self.u0 = self.side.u0

    @classmethod
    def with_controller(cls, vehicle, env, controller: Controller, reference: ReferenceFn, seed: int = 0,
                        land_at: float | None = None, model=None, **kw) -> InProcessRunner:
        """A runner whose core flies ``reference`` on the true state, armed from the start."""
        core = FlightCore(model or controller.model, controller, TrajectoryGuidance(reference, land_at))
        return cls(vehicle, env, core, seed=seed, **kw)

    def run(self, x0: np.ndarray, duration: float, on_ground: bool | None = None) -> FlightLog:
        side, core = self.side, self.core
        side.start(x0, duration)
        if on_ground is None:
            on_ground = side.on_ground0
        observe, advance, command_u, record, step = side.observe, side.advance, side.command_u, side.record, core.step
        side.want_truth = True
        t_us, samples, truth = observe()
        pos, yaw = initial_condition(truth)
        core.reset(0, pos, yaw, on_ground=on_ground, armed=True)
        side.want_truth = core.feedback == "truth"     # the filter never sees the truth: skip making it
        requests = getattr(core, "fault_requests", None)
        while True:
            out = step(t_us, samples, truth)
            if requests:       # MAV_CMD_INJECT_FAILURE at step k: from tick k + 2, as over the lockstep link
                _inject_requests(side, requests)
            rec = core.record
            sp, st, sat = rec.setpoint, rec.state, out.saturated
            advance()
            command_u(out.u, out.armed)
            if not record(None if sp is None else (sp.position[0], sp.position[1], sp.position[2], sp.yaw),
                          None if st is None else (st.position, st.velocity, st.quaternion),
                          bool(sat[0] or sat[1] or sat[2] or sat[3])):
                break
            t_us, samples, truth = observe()
        return side.finish()
