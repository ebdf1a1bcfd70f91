"""Laser rangefinder: distance along the body's down axis to flat ground.

The sensor sits at ``offset`` (body FRD, from the IMU point the filter navigates).  With the ground the
plane z = ``ground_z`` (NED, the origin is home on the ground so normally 0), the ray from the sensor along
body +z meets it after

    rho = (ground_z - p_z - (R r)_z) / R33,        R33 = cos(tilt)

so the reading lengthens with tilt (height above ground h = rho cos(tilt) for a sensor at the IMU).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from ...mathk import dcm_row2
from . import Measurement, rotation

NE = 15


class RangeConfig(NamedTuple):
    offset: np.ndarray      # (3,) body FRD, m, from the IMU
    noise: float            # m, 1 sigma
    max_tilt: float         # rad: beyond it the flat-ground model is not trusted
    ground_z: float = 0.0   # NED z of the flat ground (m)


def predict(xn: np.ndarray, cfg: RangeConfig) -> float:
    """Predicted range (m); NaN when the body down axis does not point at the ground."""
    R = rotation(xn)
    r33 = R[2, 2]
    if r33 <= 1e-6:
        return math.nan
    return (cfg.ground_z - xn[2] - R[2] @ cfg.offset) / r33


@njit(cache=True)
def _kernel(xn, distance_m, off, noise, cos_max_tilt, ground_z, y, H, R):
    r31, r32, r33 = dcm_row2(xn[6], xn[7], xn[8], xn[9])
    if r33 < cos_max_tilt or r33 <= 1e-6:
        return False
    num = ground_z - xn[2] - (r31 * off[0] + r32 * off[1] + r33 * off[2])
    h = num / r33
    H[0, :] = 0.0
    H[0, 2] = -1.0 / r33
    # d(r3 . r)/d(dtheta) = r x r3 ; d(R33)/d(dtheta) = e3 x r3 = (-r32, r31, 0)
    dn0 = -(off[1] * r33 - off[2] * r32)
    dn1 = -(off[2] * r31 - off[0] * r33)
    dn2 = -(off[0] * r32 - off[1] * r31)
    i2 = 1.0 / (r33 * r33)
    H[0, 6] = (dn0 * r33 + num * r32) * i2
    H[0, 7] = (dn1 * r33 - num * r31) * i2
    H[0, 8] = dn2 * r33 * i2
    y[0] = distance_m - h
    R[0, 0] = noise * noise
    return True


def model(xn: np.ndarray, distance_m: float, cfg: RangeConfig) -> Measurement | None:
    y, H, R = np.empty(1), np.empty((1, NE)), np.empty((1, 1))
    if not _kernel(xn, distance_m, cfg.offset, cfg.noise, math.cos(cfg.max_tilt), cfg.ground_z, y, H, R):
        return None
    return Measurement(y, H, R)
