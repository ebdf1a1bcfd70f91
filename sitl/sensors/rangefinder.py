"""Laser rangefinder (Garmin LIDAR-Lite v3 class) along the body's down axis, to flat ground at NED z = 0.

Geometry: the sensor sits at ``r`` (``range_pos_*``, body FRD from the CoM) and measures along body +z.  With
``h`` the sensor's height above the ground plane (home ground is NED z = 0, see ``sitl.model``) and
``cos(tilt) = R[2, 2]`` (the world-down component of body z), the true slant range is h / cos(tilt).

No return (NaN): the beam does not point at the ground (cos(tilt) <= 0), the ground is beyond ``range_max_m``,
or a dropout (probability ``range_dropout_prob`` per sample).  Otherwise the reading is the slant range plus
white noise (``range_noise_std``), held at ``range_min_m`` from below, quantised to ``range_quantum_m`` (1 cm:
MAVLink DISTANCE_SENSOR carries whole centimetres) and rounded through float32.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.inputs import RangeSample

from ._random import Block
from .params import SensorParams

P_RX, P_RY, P_RZ, P_MIN, P_MAX, P_SIG, P_Q, P_DROP = range(8)


@njit(cache=True)
def slant_range(x, rx, ry, rz):
    """True range (m) from a sensor at body offset (rx, ry, rz) along body +z to the plane z = 0 (NaN if the
    beam does not hit the ground ahead of the sensor)."""
    qw, qx, qy, qz = x[3], x[4], x[5], x[6]
    r20 = 2.0 * (qx * qz - qw * qy)
    r21 = 2.0 * (qy * qz + qw * qx)
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
    h = -(x[2] + r20 * rx + r21 * ry + r22 * rz)
    if r22 <= 1e-9 or h < 0.0:
        return math.nan
    return h / r22


@njit(cache=True)
def range_kernel(x, P, z, u):
    """One reading (m, float32-representable, NaN for no return); z a standard normal, u a uniform [0, 1)."""
    d = slant_range(x, P[P_RX], P[P_RY], P[P_RZ])
    if not (d <= P[P_MAX]) or u < P[P_DROP]:
        return math.nan
    d += P[P_SIG] * z
    if d < P[P_MIN]:
        d = P[P_MIN]
    if P[P_Q] > 0.0:
        d = math.floor(d / P[P_Q] + 0.5) * P[P_Q]
    return float(np.float32(d))


class Rangefinder:
    """``measure(t_us, x) -> RangeSample``."""

    def __init__(self, p: SensorParams, rng: np.random.Generator):
        self.rng = rng
        self._P = np.array([p.range_pos_x, p.range_pos_y, p.range_pos_z, p.range_min_m, p.range_max_m,
                            p.range_noise_std, p.range_quantum_m, p.range_dropout_prob])
        self.min_m = float(np.float32(p.range_min_m))
        self.max_m = float(np.float32(p.range_max_m))
        self._z = Block(rng)
        self._u = Block(rng, uniform=True)

    def measure(self, t_us: int, x: np.ndarray) -> RangeSample:
        i = self._z.take(1)
        j = self._u.take(1)
        d = range_kernel(x, self._P, self._z.buf[i], self._u.buf[j])
        return RangeSample(t_us, d, self.min_m, self.max_m)
