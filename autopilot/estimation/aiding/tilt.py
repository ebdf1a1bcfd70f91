"""Two-axis inclinometer: roll and pitch (ZYX Euler) of the body relative to the local level.

Valid only at rest on the ground (the filter fuses it only while told it is on the ground and the
sample says ``valid``).  With r3 the third row of R (body->NED): roll = atan2(R32, R33),
pitch = -asin(R31); d R3j / d dtheta = e_j x r3 for the body-frame attitude error.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import Measurement, rotation

NE = 15


class TiltConfig(NamedTuple):
    noise: float            # rad, 1 sigma per axis


def predict(xn: np.ndarray) -> np.ndarray:
    R = rotation(xn)
    return np.array([math.atan2(R[2, 1], R[2, 2]), -math.asin(max(-1.0, min(1.0, R[2, 0])))])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def model(xn: np.ndarray, roll: float, pitch: float, cfg: TiltConfig) -> Measurement | None:
    R = rotation(xn)
    r3 = R[2]
    r31, r32, r33 = r3
    if 1.0 - abs(r31) < 1e-6:
        return None                                  # pitch +-90 deg: roll undefined
    # e_j x r3 for j = 1, 2, 3
    d31 = np.array([0.0, -r33, r32])
    d32 = np.array([r33, 0.0, -r31])
    d33 = np.array([-r32, r31, 0.0])
    H = np.zeros((2, NE))
    H[0, 6:9] = (r33 * d32 - r32 * d33) / (r32 * r32 + r33 * r33)
    H[1, 6:9] = -d31 / math.sqrt(1.0 - r31 * r31)
    h = np.array([math.atan2(r32, r33), -math.asin(r31)])
    y = np.array([_wrap(roll - h[0]), pitch - h[1]])
    return Measurement(y, H, np.eye(2) * cfg.noise * cfg.noise)
