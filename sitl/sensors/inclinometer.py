"""Two-axis inclinometer (static tilt sensor) at the centre of mass, 10 Hz by default.

It senses the direction of the specific force f (body FRD, the same quantity an accelerometer reads): at rest
f = -R^T g, so roll = atan2(-f_y, -f_z) and pitch = atan2(f_x, sqrt(f_y^2 + f_z^2)) are the ZYX Euler roll and
pitch of the body.  Any acceleration corrupts it, which is why the reading is only ``valid`` on the ground:
all four feet (``VehicleParams.leg_*``, the plant's contact points) within ``incl_contact_tol_m`` of the
ground plane.  Off the ground the (corrupted) reading is still delivered, flagged invalid.

Errors: a turn-on bias per axis drawn once per run (``incl_bias_std``) and white noise (``incl_noise_std``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.inputs import TiltSample

from .. import model
from ..params import VehicleParams
from ._random import Block
from .params import SensorParams

_SF = model.AUX_SPECIFIC_FORCE


@njit(cache=True)
def feet_on_ground(x, leg_x, leg_y, leg_z, tol):
    """Number of the four feet (+-leg_x, +-leg_y, leg_z in body FRD) within ``tol`` of the plane z = 0."""
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    n = 0
    for k in range(4):
        fx = leg_x if (k == 0 or k == 1) else -leg_x
        fy = leg_y if (k == 0 or k == 2) else -leg_y
        if x[2] + r20 * fx + r21 * fy + r22 * leg_z >= -tol:
            n += 1
    return n


@njit(cache=True)
def tilt_kernel(aux, bias_r, bias_p, sig, z0, z1, out):
    fx, fy, fz = aux[_SF], aux[_SF + 1], aux[_SF + 2]
    out[0] = math.atan2(-fy, -fz) + bias_r + sig * z0
    out[1] = math.atan2(fx, math.sqrt(fy * fy + fz * fz)) + bias_p + sig * z1


class Inclinometer:
    """``measure(t_us, x, aux) -> TiltSample``."""

    def __init__(self, p: SensorParams, rng: np.random.Generator, vehicle: VehicleParams):
        self.rng = rng
        self.bias = rng.normal(0.0, p.incl_bias_std, 2) if p.incl_bias_std > 0 else np.zeros(2)
        self.noise_std = p.incl_noise_std
        self.tol = p.incl_contact_tol_m
        self.legs = (vehicle.leg_x, vehicle.leg_y, vehicle.leg_z)
        self._z = Block(rng)
        self._out = np.empty(2, dtype=np.float32)

    def on_ground(self, x: np.ndarray) -> bool:
        return feet_on_ground(x, self.legs[0], self.legs[1], self.legs[2], self.tol) == 4

    def measure(self, t_us: int, x: np.ndarray, aux: np.ndarray) -> TiltSample:
        i = self._z.take(2)
        zb = self._z.buf
        tilt_kernel(aux, self.bias[0], self.bias[1], self.noise_std, zb[i], zb[i + 1], self._out)
        roll, pitch = self._out.tolist()
        return TiltSample(t_us, roll, pitch, self.on_ground(x))
