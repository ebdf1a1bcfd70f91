"""Fast in-process runner: the plant, the sensors and the flight core wired directly, no sockets.

Physics at ``PHYSICS_RATE`` (1000 Hz), control at ``CONTROL_RATE`` (500 Hz, the flight core's): every
``PHYSICS_RATE // CONTROL_RATE`` physics steps the core is stepped once with the samples that arrived (and the
true state, for truth feedback); its command acts from the next control period (zero-order hold).
Simulation time is the only clock; the wind and the sensors are seeded from the run's seed, so the same seed
gives the same flight bit for bit.  The two-process shell (``sitl.hil``, ``autopilot.__main__``) runs the
same core and plant and must give the same flight.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot.actuators import encode_controls
from autopilot.control.base import Controller, Setpoint
from autopilot.core import CONTROL_PERIOD_US, CONTROL_RATE, FlightCore, TrajectoryGuidance
from autopilot.inputs import TruthSample

from . import model
from .actuators import decode_controls
from .environment import WindField
from .params import EnvironmentParams, VehicleParams
from .plant import Plant, PlantError, quat_to_dcm, quat_to_euler, tilt_angle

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
    ref: np.ndarray               # (n, 4) reference position NED + yaw
    u: np.ndarray                 # (n, 4) commands [theta_s0, theta_lc, theta_ls, theta_a0] rad
    saturated: np.ndarray         # (n,) any allocation channel at a limit
    wind: np.ndarray              # (n, 3) NED air velocity at the vehicle
    stable: bool = True
    reason: str = ""
    est: np.ndarray | None = None  # (n, 10) the core's state estimate: position NED, velocity NED, quaternion
    stable: bool = True
    reason: str = ""
    wall_time_s: float = 0.0


ReferenceFn = Callable[[float], Setpoint]


def truth_sample(t_us: int, x: np.ndarray) -> TruthSample:
    """The plant's true state as the flight software's ``TruthSample`` (float32-rounded, as on the link)."""
    R = quat_to_dcm(x[3:7])
    v = R @ x[7:10]
    f = _f32
    return TruthSample(t_us, (f(x[0]), f(x[1]), f(x[2])), (f(v[0]), f(v[1]), f(v[2])),
                       (f(x[3]), f(x[4]), f(x[5]), f(x[6])), (f(x[10]), f(x[11]), f(x[12])))


def _f32(v) -> float:
    return float(np.float32(v))


class InProcessRunner:
    """The in-process shell: plant + sensors + the flight core, wired directly (no sockets).

    Each control tick k (t_k = k / CONTROL_RATE): the sensors are sampled from the plant state at t_k, the
    core is stepped with the samples that arrive at t_k (and the true state, for ``feedback="truth"``), and
    its command is applied from t_{k+1} (one control period of computation delay, as in the two-process
    shell, where the autopilot computes while the plant steps).  The command crosses the same HIL encoding
    (``autopilot.actuators`` -> ``sitl.actuators``) as on the link, so both shells fly bit-identical flights.
    ``u0`` is the command held during the first period (trim for a hover start, idle for a ground start).
    """

    def __init__(self, vehicle: VehicleParams, env: EnvironmentParams, core: FlightCore, seed: int = 0,
                 wind: WindField | None = None, sensors=None, u0=None):
        self.vehicle, self.env = vehicle, env
        self.wind = WindField.from_params(env, seed) if wind is None else wind
        self.plant = Plant(vehicle, env, self.wind)
        self.core = core
        self.sensors = sensors
        self.seed = seed
        self.idle_u = np.array([vehicle.collective_min, 0.0, 0.0, 0.0])
        self.u0 = self.idle_u.copy() if u0 is None else np.asarray(u0, dtype=float).copy()

    @classmethod
    def with_controller(cls, vehicle, env, controller: Controller, reference: ReferenceFn, seed: int = 0,
                        land_at: float | None = None, model=None, **kw) -> InProcessRunner:
        """A runner whose core flies ``reference`` on the true state, armed from the start."""
        core = FlightCore(model or controller.model, controller, TrajectoryGuidance(reference, land_at))
        return cls(vehicle, env, core, seed=seed, **kw)

    def run(self, x0: np.ndarray, duration: float, on_ground: bool | None = None) -> FlightLog:
        dt = 1.0 / PHYSICS_RATE
        sub = PHYSICS_RATE // CONTROL_RATE
        dtc = sub * dt
        n_ctrl = int(round(duration * CONTROL_RATE))
        T = np.empty(n_ctrl + 1)
        X = np.empty((n_ctrl + 1, model.NX))
        REF = np.empty((n_ctrl + 1, 4))
        U = np.empty((n_ctrl + 1, 4))
        EST = np.full((n_ctrl + 1, 10), np.nan)
        SAT = np.zeros(n_ctrl + 1, dtype=bool)
        W = np.empty((n_ctrl + 1, 3))
        x = np.array(x0, dtype=float)
        bufs = (np.empty_like(x), np.empty_like(x))
        stable, reason = True, ""
        jumps = np.zeros(n_ctrl + 1, dtype=bool)
        n_jumps = 0
        half_range = 0.5 * np.array([self.vehicle.collective_max - self.vehicle.collective_min,
                                     2 * self.vehicle.cyclic_max, 2 * self.vehicle.cyclic_max,
                                     self.vehicle.collective_max - self.vehicle.collective_min])
        core = self.core
        if on_ground is None:
            on_ground = bool(x[2] > -self.vehicle.leg_z - 0.05)
        _, _, yaw0 = quat_to_euler(x[3:7])
        core.reset(0, x[0:3], yaw0, on_ground=on_ground, armed=True)
        sensors = self.sensors
        u_applied = self.u0.copy()
        u_next = np.empty(4)
        idle_coll = self.vehicle.collective_min
        sp_last = np.array([x[0], x[1], x[2], yaw0])
        wall0 = time.perf_counter()
        k = 0
        for k in range(n_ctrl + 1):
            t = k * dtc
            t_us = k * CONTROL_PERIOD_US
            truth = truth_sample(t_us, x)
            samples = sensors.sample(k, t_us, x, self.plant) if sensors is not None else ()
            out = core.step(t_us, samples, truth)
            rec = core.record
            sp = rec.setpoint
            if sp is not None:
                sp_last[:3], sp_last[3] = sp.position, sp.yaw
            st = rec.state
            T[k], X[k] = t, x
            REF[k] = sp_last
            U[k], SAT[k] = u_applied, bool(np.any(out.saturated))
            EST[k, 0:3], EST[k, 3:6], EST[k, 6:10] = st.position, st.velocity, st.quaternion
            W[k] = self.plant.wind_at(t, x)
            tilt = float(tilt_angle(x[3:7]))
            err = float(np.linalg.norm(x[0:3] - sp_last[:3]))
            if not np.all(np.isfinite(x)):
                stable, reason = False, f"non-finite state at t = {t:.2f} s"
            elif tilt > MAX_TILT_STABLE:
                stable, reason = False, f"tilt {math.degrees(tilt):.0f} deg at t = {t:.2f} s (diverged)"
            elif err > MAX_ERROR_STABLE:
                stable, reason = False, f"position error {err:.0f} m at t = {t:.2f} s (diverged)"
            nwin = int(CHATTER_WINDOW_S * CONTROL_RATE)
            jumps[k] = k > 0 and bool(np.any(np.abs(U[k] - U[k - 1]) > half_range))
            n_jumps += int(jumps[k]) - (int(jumps[k - nwin]) if k >= nwin else 0)
            if stable and n_jumps > MAX_CHATTER_JUMPS:
                stable, reason = False, (
                    f"limit cycle: {n_jumps} actuator commands jumped by over half their range in the "
                    f"{CHATTER_WINDOW_S:g} s before t = {t:.2f} s (saturated oscillation)")
            if not stable or k == n_ctrl:
                break
            try:
                for j in range(sub):
                    x = self.plant.step(x, u_applied, t + j * dt, dt, bufs[j % 2])
                x = x.copy()
            except PlantError as exc:
                stable, reason = False, str(exc)
                break
            # the command computed at t_k acts from t_{k+1}, through the HIL channel encoding
            decode_controls(encode_controls(out.u, out.armed), out.armed, idle_coll, u_next)
            u_applied, u_next = u_next, u_applied
        n = k + 1
        return FlightLog(t=T[:n], state=X[:n], ref=REF[:n], u=U[:n], saturated=SAT[:n], wind=W[:n],
                         est=EST[:n], stable=stable, reason=reason, wall_time_s=time.perf_counter() - wall0)
