"""The flight core: the one object both shells run (the in-process runner and the autopilot process).

``FlightCore.step(t_us, samples, truth)`` is called once per control period (``CONTROL_RATE``, 500 Hz) with
the sensor samples that *arrived* since the previous call (``autopilot.inputs``) and returns the actuator
command for the next period.  It owns the navigation filter (or takes the true state, ``feedback="truth"``),
the controller (chosen by name), the setpoint source (a ``Guidance``: a scenario trajectory here, the mission
executor and modes in the autopilot process) and landing detection on its own state estimate.  No sockets,
threads or clocks: ``t_us`` (simulation time, integer microseconds) is its only clock.

Frames and units at this boundary: NED world, FRD body, quaternions (w, x, y, z) body->NED, SI, radians.
The command is the thesis's u = [theta_s0, theta_lc, theta_ls, theta_a0] (rad) plus the armed flag; a
disarmed (or landed) vehicle commands ``idle_u`` = [minimum collective, 0, 0, 0] with the rotors at speed.

Timing, as on a real flight computer: the command computed from period k's samples acts from period k+1
(one control period of computation delay).  The shells apply it that way; the design tools
(``control/design/loops.py``) model the same one-sample delay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np
from numba import njit

from .control.base import Command, Controller, Setpoint, VehicleState
from .hover_model import HoverModel
from .inputs import Sample, TruthSample

CONTROL_RATE = 500                      # Hz; divides the simulator's 1000 Hz physics rate
CONTROL_PERIOD_US = 1_000_000 // CONTROL_RATE
FEEDBACKS = ("truth", "ekf")


class CoreError(ValueError):
    pass


class GuidanceOutput(NamedTuple):
    """What to fly now.  ``setpoint`` None means: stay idle on the ground (nothing to fly).  ``landing``
    says the setpoint is a touchdown (the land detector may then declare the vehicle landed)."""

    setpoint: Setpoint | None
    landing: bool = False


class Guidance(Protocol):
    def update(self, t: float, est: VehicleState, landed: bool) -> GuidanceOutput: ...


@njit(cache=True)
def _trajectory_kernel(t, t0, t1, step, seg_start, seg_end, ex, out):
    """``guidance.trajectory.Trajectory.__call__`` at ``t`` into ``out`` (3 x 4: position, velocity,
    acceleration rows over n, e, d, yaw), the same arithmetic in the same order, so the values are the same
    bit for bit: the segment in force is the last one started by ``t`` (``bisect_right(t0, t) - 1``; -1: none
    yet, the start is ``seg_end[-1]``).  The powers are ``math.pow`` with the exponents read from ``ex``
    ([2, 3, 4, 5]) at run time: the C library's ``pow``, as Python's ``tau**3`` (no compile-time rewrite of
    a constant power into products, which may round differently)."""
    lo, hi = 0, t0.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        if t < t0[mid]:
            hi = mid
        else:
            lo = mid + 1
    i = lo - 1
    row = i if i >= 0 else seg_end.shape[0] - 1
    if i < 0 or step[i] or t >= t1[i]:
        for j in range(4):
            out[0, j] = seg_end[row, j]
            out[1, j] = 0.0
            out[2, j] = 0.0
        return
    ts = t0[i]
    T = t1[i] - ts
    tau = (t - ts) / T
    tau2, tau3, tau4, tau5 = math.pow(tau, ex[0]), math.pow(tau, ex[1]), math.pow(tau, ex[2]), math.pow(tau, ex[3])
    p = 10 * tau3 - 15 * tau4 + 6 * tau5
    pv = 30 * tau2 - 60 * tau3 + 30 * tau4
    pa = 60 * tau - 180 * tau2 + 120 * tau3
    T2 = math.pow(T, ex[0])
    for j in range(4):
        d = seg_end[row, j] - seg_start[row, j]
        out[0, j] = seg_start[row, j] + d * p
        out[1, j] = d * pv / T
        out[2, j] = d * pa / T2


_POWERS = np.array([2.0, 3.0, 4.0, 5.0])
_ndarray = np.ndarray
_new_tuple = tuple.__new__


class TrajectoryGuidance:
    """A fixed reference trajectory (a scenario's); the last ``landing_window`` s before ``land_at`` (the
    time the reference reaches the ground) are a touchdown.  A ``guidance.trajectory.Trajectory`` of
    step and minimum-jerk segments is evaluated by a compiled kernel (the same values); any other callable
    ``trajectory(t) -> Setpoint`` is called as it is."""

    def __init__(self, trajectory, land_at: float | None = None, landing_window: float = 1.0):
        self.trajectory = trajectory
        self.land_at = land_at
        self.landing_window = landing_window
        self._land_from = math.inf if land_at is None else land_at - landing_window
        self._tables = None
        segs = getattr(trajectory, "segments", None)
        start = getattr(trajectory, "start", None)
        if (type(trajectory).__name__ == "Trajectory" and segs is not None and start is not None
                and all(sg.kind in ("step", "minjerk") for sg in segs)
                and all(segs[i].t0 <= segs[i + 1].t0 for i in range(len(segs) - 1))):
            n = len(segs)
            # the value at t is the last segment started by t (each one overwrites the earlier ones)
            self._t0 = np.array([float(sg.t0) for sg in segs])
            self._t1 = np.array([float(sg.t1) for sg in segs])
            self._step = np.array([sg.kind == "step" for sg in segs], dtype=np.bool_)
            # row -1 (no segment started yet): "end" = the start
            self._tables = (np.array([sg.start for sg in segs] + [start], dtype=float).reshape(n + 1, 4),
                            np.array([sg.end for sg in segs] + [start], dtype=float).reshape(n + 1, 4))

    def setpoint(self, t: float) -> Setpoint:
        tab = self._tables
        if tab is None:
            return self.trajectory(t)
        o = np.empty((3, 4))
        _trajectory_kernel(float(t), self._t0, self._t1, self._step, tab[0], tab[1], _POWERS, o)
        return Setpoint(o[0, :3], float(o[0, 3]), o[1, :3], o[2, :3])     # (positional: the fastest call)

    def update(self, t: float, est: VehicleState, landed: bool) -> GuidanceOutput:
        return _new_tuple(GuidanceOutput, (self.setpoint(t), t >= self._land_from))


@dataclass(frozen=True)
class LandDetectorParams:
    """Touchdown on the estimate: within ``height_tol`` of the touchdown setpoint and slower than
    ``speed_tol`` vertically while the guidance says it is landing."""

    height_tol: float = 0.03     # m
    speed_tol: float = 0.1       # m/s
    liftoff_height: float = 0.10  # m above the resting height: the vehicle has left the ground


class CoreOutput(NamedTuple):
    u: np.ndarray            # (4,) rad, [theta_s0, theta_lc, theta_ls, theta_a0]
    armed: bool
    saturated: np.ndarray    # (4,) bool per allocation channel (thrust, roll, pitch, yaw)


def truth_to_state(s: TruthSample) -> VehicleState:
    return VehicleState(np.array(s.position), np.array(s.velocity), np.array(s.quaternion), np.array(s.rates))


@dataclass
class CoreRecord:
    """What the core used in the last step (for logs and telemetry)."""

    t_us: int = 0
    state: VehicleState | None = None
    setpoint: Setpoint | None = None
    command: Command | None = None
    info: dict = field(default_factory=dict)


class FlightCore:
    def __init__(self, model: HoverModel, controller: Controller, guidance: Guidance | None = None,
                 feedback: str = "truth", estimator=None, land: LandDetectorParams | None = None):
        if feedback not in FEEDBACKS:
            raise CoreError(f"unknown feedback {feedback!r}: choose one of {', '.join(FEEDBACKS)}")
        if feedback == "ekf" and estimator is None:
            raise CoreError("feedback 'ekf' needs an estimator")
        self.model = model
        self.controller = controller
        self.guidance = guidance
        self.feedback = feedback
        self.estimator = estimator
        self.land = land or LandDetectorParams()
        self.dt = CONTROL_PERIOD_US * 1e-6
        self.idle_u = np.array([model.collective_limits[0], 0.0, 0.0, 0.0])
        self._no_sat = np.zeros(4, dtype=bool)
        self.armed = False
        self.landed = True
        self.on_ground = True
        self.ground_z = math.inf        # NED z of the centre of mass resting on the ground (from reset/landing)
        self._at_rest: bool | None = None   # what the estimator was last told (idle on the ground)
        self.record = CoreRecord()
        # MAV_CMD_INJECT_FAILURE requests (FAILURE_UNIT, FAILURE_TYPE, instance) for the simulator, queued by the
        # GCS command handler at step k; the shells drain them (applied from tick k + 2 in both)
        self.fault_requests: list = []

    # ---- lifecycle
    def reset(self, t_us: int, position_ned, yaw: float = 0.0, on_ground: bool = True,
              armed: bool = False) -> None:
        """Initial condition of the flight software: where it starts (home-relative NED, m; heading, rad),
        whether it starts on the ground, and armed or not."""
        self.controller.reset()
        self.on_ground = on_ground
        self.ground_z = float(position_ned[2]) if on_ground else math.inf
        self.landed = on_ground and not armed
        self.armed = armed
        if self.estimator is not None:
            self.estimator.reset(t_us, position_ned=tuple(float(v) for v in position_ned), yaw=float(yaw))
            self.estimator.set_on_ground(on_ground)
        self._at_rest = None
        self.record = CoreRecord(t_us=t_us)

    def arm(self) -> None:
        if not self.armed:
            self.controller.reset()
        self.armed = True
        self.landed = False

    def disarm(self) -> None:
        self.armed = False

    def _set_at_rest(self, at_rest: bool) -> None:
        """Tell the estimator whether the vehicle rests (idle command on the ground: zero-rate aiding holds)
        or the controller flies it (armed on its feet it is nearly weightless and turns slowly)."""
        if at_rest != self._at_rest:
            self._at_rest = at_rest
            f = getattr(self.estimator, "set_at_rest", None)
            if f is not None:
                f(at_rest)

    # ---- the step
    def estimate(self, t_us: int, samples: Sequence[Sample], truth: TruthSample | None) -> VehicleState:
        if self.feedback == "truth":
            if truth is None:
                raise CoreError("feedback 'truth' needs the true state every step")
            return truth_to_state(truth)
        est = self.estimator
        for s in samples:
            est.handle(s)
        p, v, q, w = est.output()
        if type(p) is _ndarray and type(v) is _ndarray and type(q) is _ndarray and type(w) is _ndarray:
            return VehicleState(p, v, q, w)           # (NavFilter's output: arrays already; positional: fastest)
        return VehicleState(np.asarray(p), np.asarray(v), np.asarray(q), np.asarray(w))

    def step(self, t_us: int, samples: Sequence[Sample], truth: TruthSample | None = None) -> CoreOutput:
        st = self.estimate(t_us, samples, truth)
        t = t_us * 1e-6
        g = self.guidance.update(t, st, self.landed) if self.guidance is not None else GuidanceOutput(None)
        sp = g.setpoint
        rec = self.record
        rec.t_us, rec.state, rec.setpoint = t_us, st, sp
        if self.armed and sp is not None and g.landing and self._touched_down(st, sp):
            self.armed = False
            self.landed = True
            self.ground_z = float(st.position[2])
        if self.armed and sp is not None and not (self.on_ground and self.estimator is not None
                                                   and not getattr(self.estimator, "aligned", True)):
            # (on the ground the estimator aligns first: idle, at rest, until it has levelled)
            if self._at_rest is not False:
                self._set_at_rest(False)
            cmd = self.controller.step(st, sp, self.dt)
            if self.on_ground and st.position[2] < self.ground_z - self.land.liftoff_height:
                self._set_on_ground(False)   # lifted off
            rec.command = cmd
            return _new_tuple(CoreOutput, (cmd.u, True, cmd.saturated))   # (skips the NamedTuple's Python __new__)
        if self.armed:   # armed with nothing to fly: hold idle (spinning on the ground)
            self.controller.reset()
        self._set_on_ground(True)
        if self._at_rest is not True:
            self._set_at_rest(True)
        rec.command = None
        return _new_tuple(CoreOutput, (self.idle_u, self.armed, self._no_sat))

    def _touched_down(self, st: VehicleState, sp: Setpoint) -> bool:
        return (abs(st.position[2] - sp.position[2]) < self.land.height_tol
                and abs(st.velocity[2]) < self.land.speed_tol)

    def _set_on_ground(self, on_ground: bool) -> None:
        if on_ground != self.on_ground:
            self.on_ground = on_ground
            if self.estimator is not None:
                self.estimator.set_on_ground(on_ground)


def hold_time_us(t: float) -> int:
    """Simulation seconds -> the integer microsecond clock, rounded to whole control periods."""
    return int(round(t * CONTROL_RATE)) * CONTROL_PERIOD_US


__all__ = ["CONTROL_PERIOD_US", "CONTROL_RATE", "CoreError", "CoreOutput", "FlightCore", "Guidance",
           "GuidanceOutput", "LandDetectorParams", "TrajectoryGuidance", "hold_time_us"]
