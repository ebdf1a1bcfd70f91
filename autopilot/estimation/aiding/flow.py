"""Navigation-camera optical flow (integrated over one frame interval, MAVLink HIL_OPTICAL_FLOW convention).

Sign convention (``autopilot.inputs.FlowSample``): a right-handed rotation about body x (y) gives positive
``flow_x`` (``flow_y``); motion along +body y gives negative ``flow_x``, motion along +body x positive
``flow_y``.  The camera looks along body +z from ``offset`` (FRD, from the IMU point).  Over the interval
of length T the raw integrated flow is modelled as

    flow_x = Theta_x - T v_cy / d,      flow_y = Theta_y + T v_cx / d

with Theta = integral of (gyro - b_g) over the claimed capture interval (the filter's own IMU, i.e. the
derotation uses the filter's gyro and bias, and it is exactly this that a wrong capture stamp corrupts),
v_c = R^T v + omega x r the camera's body-frame velocity and d = (ground_z - p_z - (R r)_z) / R33 the
distance along the optical axis to flat ground.  The pipeline's own ``gyro_x/y/z`` are not used here
(only by the camera time check).  Flow-rate noise is constant in rad/s, so velocity noise grows with
height (v = flow rate x d), and scales as sqrt(ref / quality) for fewer tracked features.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import Measurement, rotation, skew

NE = 15


class FlowConfig(NamedTuple):
    offset: np.ndarray      # (3,) camera position, body FRD, m, from the IMU
    noise: float            # flow-rate noise, rad/s (1 sigma per axis)
    qual_ref: float         # quality at and above which the noise is nominal
    ground_z: float = 0.0   # NED z of the flat ground (m)


class FlowGeometry(NamedTuple):
    theta_raw: np.ndarray   # (3,) integral of the raw gyro over the claimed interval (rad)
    omega_raw: np.ndarray   # (3,) raw gyro at mid-interval (rad/s), for the lever arm
    T: float                # interval length (s)


def distance(xn: np.ndarray, cfg: FlowConfig) -> float:
    """Distance along the optical axis to the ground (m); NaN when it does not meet the ground."""
    R = rotation(xn)
    if R[2, 2] <= 1e-6:
        return math.nan
    return (cfg.ground_z - xn[2] - R[2] @ cfg.offset) / R[2, 2]


def predict(xn: np.ndarray, geo: FlowGeometry, cfg: FlowConfig) -> np.ndarray:
    """Predicted raw integrated flow (flow_x, flow_y) in rad."""
    R = rotation(xn)
    bg = xn[10:13]
    d = (cfg.ground_z - xn[2] - R[2] @ cfg.offset) / R[2, 2]
    vc = R.T @ xn[3:6] + np.cross(geo.omega_raw - bg, cfg.offset)
    th = geo.theta_raw - bg * geo.T
    return np.array([th[0] - geo.T * vc[1] / d, th[1] + geo.T * vc[0] / d])


def model(xn: np.ndarray, flow_x: float, flow_y: float, quality: float, geo: FlowGeometry,
          cfg: FlowConfig) -> Measurement | None:
    R = rotation(xn)
    r3 = R[2]
    r33 = r3[2]
    if r33 <= 0.1:
        return None
    bg = xn[10:13]
    num = cfg.ground_z - xn[2] - r3 @ cfg.offset
    d = num / r33
    if d <= 1e-3:
        return None
    vb = R.T @ xn[3:6]
    vc = vb + np.cross(geo.omega_raw - bg, cfg.offset)
    T = geo.T
    th = geo.theta_raw - bg * T
    h = np.array([th[0] - T * vc[1] / d, th[1] + T * vc[0] / d])
    # partial derivatives of d and v_c
    dd_th = (-np.cross(cfg.offset, r3) * r33 - num * np.array([-r3[1], r3[0], 0.0])) / (r33 * r33)
    dd_pz = -1.0 / r33
    dvc_v = R.T
    dvc_th = skew(vb)
    dvc_bg = skew(cfg.offset)
    H = np.zeros((2, NE))
    for row, (k, sgn) in enumerate(((1, -1.0), (0, 1.0))):
        # h_row = theta_row + sgn * T * vc[k] / d
        c = sgn * T / d
        H[row, 3:6] = c * dvc_v[k]
        H[row, 6:9] = c * dvc_th[k] - sgn * T * vc[k] / (d * d) * dd_th
        H[row, 2] = -sgn * T * vc[k] / (d * d) * dd_pz
        H[row, 9:12] = c * dvc_bg[k]
        H[row, 9 + row] -= T
    sd = cfg.noise * T * math.sqrt(max(1.0, cfg.qual_ref / max(quality, 1.0)))
    y = np.array([flow_x - h[0], flow_y - h[1]])
    return Measurement(y, H, np.eye(2) * sd * sd)
