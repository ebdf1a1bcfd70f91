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


def model(xn: np.ndarray, distance_m: float, cfg: RangeConfig) -> Measurement | None:
    R = rotation(xn)
    r3 = R[2]                      # third row: e3^T R
    r33 = r3[2]
    if r33 < math.cos(cfg.max_tilt) or r33 <= 1e-6:
        return None
    num = cfg.ground_z - xn[2] - r3 @ cfg.offset
    h = num / r33
    H = np.zeros((1, NE))
    H[0, 2] = -1.0 / r33
    # d(r3 . r)/d(dtheta) = r x r3 ; d(R33)/d(dtheta) = e3 x r3
    d_num = -np.cross(cfg.offset, r3)
    d_r33 = np.array([-r3[1], r3[0], 0.0])     # e3 x r3
    H[0, 6:9] = (d_num * r33 - num * d_r33) / (r33 * r33)
    return Measurement(np.array([distance_m - h]), H, np.array([[cfg.noise * cfg.noise]]))
