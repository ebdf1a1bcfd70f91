"""The plant's core: ``Plant.step(state, actuators, t, dt) -> state``.

A thin, allocation-light shell around the compiled model in ``sitl.model``: it evaluates the environment
(density with altitude, wind at the vehicle) once per step and calls one fixed-step RK4 step.  Frames and
units are those of ``sitl.model`` (NED world, FRD body, scalar-first quaternion body->world, SI, rad).
"""

from __future__ import annotations

import math

import numpy as np

from . import model
from .environment import Atmosphere
from .params import EnvironmentParams, VehicleParams


class PlantError(RuntimeError):
    """The model could not be evaluated (unconverged inflow, non-finite state)."""


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles -> quaternion (w, x, y, z), body->world."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ])


def quat_to_euler(q) -> tuple[float, float, float]:
    """Quaternion (w, x, y, z) body->world -> ZYX Euler angles (roll, pitch, yaw), rad."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def tilt_angle(q):
    """Angle (rad) between body z and world z for quaternion(s) (w, x, y, z); works on (..., 4) arrays."""
    q = np.asarray(q)
    return np.arccos(np.clip(1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1.0, 1.0))


def quat_to_dcm(q) -> np.ndarray:
    R = np.empty((3, 3))
    model.quat_to_dcm(q[0], q[1], q[2], q[3], R)
    return R


def quat_to_dcm_batch(q: np.ndarray) -> np.ndarray:
    """Body->NED rotation matrices (n, 3, 3) of quaternions (n, 4), scalar first (flight-log analysis)."""
    w, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (qy**2 + qz**2)
    R[:, 0, 1] = 2 * (qx * qy - w * qz)
    R[:, 0, 2] = 2 * (qx * qz + w * qy)
    R[:, 1, 0] = 2 * (qx * qy + w * qz)
    R[:, 1, 1] = 1 - 2 * (qx**2 + qz**2)
    R[:, 1, 2] = 2 * (qy * qz - w * qx)
    R[:, 2, 0] = 2 * (qx * qz - w * qy)
    R[:, 2, 1] = 2 * (qy * qz + w * qx)
    R[:, 2, 2] = 1 - 2 * (qx**2 + qy**2)
    return R


class Plant:
    """Nonlinear coaxial-helicopter plant, stepped at a fixed rate.

    ``wind`` is any object with ``velocity(t, pos_ned) -> (3,)`` NED air velocity (m/s); by default the
    steady wind of the environment parameters.
    """

    def __init__(self, vehicle: VehicleParams, env: EnvironmentParams, wind=None):
        self.vehicle = vehicle
        self.env = env
        self.consts = model.make_consts(vehicle, env)
        self.wind = wind
        self._steady_wind = np.array([env.wind_north, env.wind_east, env.wind_down], dtype=float)
        self.atmosphere = Atmosphere(env)
        self._aux = np.zeros(model.NAUX)
        self._u = np.zeros(model.NU)

    # ---- environment at the vehicle
    def density(self, pos_ned) -> float:
        """Air density (kg/m^3) at a NED position (height above home = -z)."""
        return self.atmosphere.density(-pos_ned[2])

    def wind_at(self, t: float, pos_ned) -> np.ndarray:
        if self.wind is None:
            return self._steady_wind
        return np.asarray(self.wind.velocity(t, pos_ned[:3]), dtype=float)

    # ---- states
    def resting_state(self, north: float = 0.0, east: float = 0.0, yaw: float = 0.0) -> np.ndarray:
        """Sitting level on the ground, legs compressed by the weight, rotors at speed, controls centred."""
        v, e = self.vehicle, self.env
        x = np.zeros(model.NX)
        x[0], x[1] = north, east
        x[2] = -v.leg_z + v.mass * e.gravity / (4 * v.ground_stiffness)
        x[3:7] = euler_to_quat(0.0, 0.0, yaw)
        x[17] = x[20] = 0.0
        return x

    def hover_state(self, altitude: float, trim=None, north: float = 0.0, east: float = 0.0,
                    yaw: float = 0.0) -> np.ndarray:
        """Free hover at an altitude; with a ``Trim`` the servos and flapping start at their trim values."""
        x = np.zeros(model.NX)
        x[0], x[1], x[2] = north, east, -altitude
        x[3:7] = euler_to_quat(0.0, 0.0, yaw)
        if trim is not None:
            x[3:7] = euler_to_quat(trim.roll, trim.pitch, yaw)
            servo = np.empty(6)
            model.mix(np.asarray(trim.u, dtype=float), self.consts, servo)
            x[17:23] = servo
            x[13:17] = trim.flapping
        return x

    # ---- dynamics
    def derivatives(self, x, u, wind_ned=None, rho=None) -> tuple[np.ndarray, np.ndarray]:
        """(xdot, aux) of the full model at one point; raises PlantError if the inflow did not converge."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        w = self._steady_wind if wind_ned is None else np.asarray(wind_ned, dtype=float)
        rho = self.density(x) if rho is None else rho
        xdot = np.empty(model.NX)
        aux = np.empty(model.NAUX)
        model.derivatives(x, u, w, rho, self.consts, xdot, aux)
        if aux[model.AUX_STATUS] != 0.0:
            raise PlantError(f"rotor inflow did not converge (tolerance {model.INFLOW_TOL:g}) at state {x}")
        return xdot, aux

    def step(self, x: np.ndarray, u, t: float, dt: float, out: np.ndarray | None = None) -> np.ndarray:
        """Advance the state by dt (s) with actuator command u = [theta_s0, theta_lc, theta_ls, theta_a0] (rad).

        Returns the new state (``out`` if given).  ``self.last`` holds the step's auxiliary outputs."""
        uu = self._u
        uu[0], uu[1], uu[2], uu[3] = u[0], u[1], u[2], u[3]
        xnew = np.empty(model.NX) if out is None else out
        status = model.rk4_step(x, uu, self.wind_at(t, x), self.density(x), dt, self.consts, xnew, self._aux)
        if status != 0.0:
            raise PlantError(f"rotor inflow did not converge at t = {t:.4f} s")
        if not math.isfinite(xnew[0] + xnew[2] + xnew[7] + xnew[10] + xnew[13]):
            raise PlantError(f"plant state became non-finite at t = {t:.4f} s")
        return xnew

    @property
    def last(self) -> np.ndarray:
        """Auxiliary outputs (model.AUX_*) at the start of the last step."""
        return self._aux
