"""IMU (Bosch BMI-160 class) sampled from the physics state at every control tick (500 Hz).

Model, per axis j, body frame FRD (the IMU axes are the body axes; no misalignment is modelled):

    gyro_j  = Q_g( sat_g( (1 + s_g,j) omega_j + b_g,j + sigma_g n ) )
    accel_j = Q_a( sat_a( (1 + s_a,j) f_j     + b_a,j + sigma_a n ) )
    f       = f_cm + omega_dot x r + omega x (omega x r)      (specific force at the IMU, m/s^2)

- ``f_cm`` is the plant's specific force at the centre of mass: all non-gravitational forces (rotors,
  fuselage drag, ground contact) over the mass, in body axes (``model.AUX_SPECIFIC_FORCE``).  Resting level
  on the ground it is (0, 0, -g): the ground reaction shows up, gravity does not.
- ``r`` is the IMU's mounting offset from the CoM (``imu_pos_*``); ``omega_dot`` the body angular
  acceleration (the state derivative ``xdot[10:13]``).  The lever-arm terms are the rigid-body acceleration
  of a point fixed in the body: a_r = a_cm + omega_dot x r + omega x (omega x r).
- white noise: discrete std sigma = N sqrt(f_s) for a noise density N (unit/sqrt(Hz)) sampled at f_s (the
  sensor's anti-alias filter keeps the band below f_s/2; this is the usual discretisation).
- bias b = turn-on bias (drawn once per run, ``imu_*_bias_std``) + random walk (std ``rw sqrt(dt)`` per
  sample, ``imu_*_bias_rw``); scale-factor errors s drawn once per run (``imu_*_scale_std``).
- saturation at +-range, then quantisation to the LSB of a 16-bit output (``imu_*_lsb``, 0 = none), then
  rounding through float32 (the value the HIL_SENSOR message carries).

The drawn per-run errors are attributes (``gyro_bias``, ``accel_bias``, ``gyro_scale``, ``accel_scale``) so
tests and the flight record can compare the filter's bias estimates with them; the flight software never
sees them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from autopilot.inputs import ImuSample

from .. import model
from ._random import Block
from .params import SensorParams

_SF = model.AUX_SPECIFIC_FORCE
_W = model.IX_RATE
N_DRAWS = 12  # normals per sample: 6 white noise, 6 bias random-walk steps

# P (parameter array) layout
P_RX, P_RY, P_RZ, P_SIG_G, P_SIG_A, P_RW_G, P_RW_A, P_SAT_G, P_SAT_A, P_LSB_G, P_LSB_A = range(11)
# S (error-state array) layout: gyro bias 0:3, accel bias 3:6, gyro scale 6:9, accel scale 9:12


@njit(cache=True)
def _quant_sat(v, sat, lsb):
    if v > sat:
        v = sat
    elif v < -sat:
        v = -sat
    if lsb > 0.0:
        v = math.floor(v / lsb + 0.5) * lsb
    return v


@njit(cache=True)
def imu_kernel(x, xdot, aux, P, S, z, i, out):
    """One IMU sample into ``out`` (float32[6]: gyro rad/s, accel m/s^2, FRD); advances the bias walk in S.

    x: plant state; xdot: its derivative (angular acceleration at 10:13); aux: the model's aux outputs
    (specific force at the CoM at AUX_SPECIFIC_FORCE); z[i:i+12]: standard normals."""
    p, q, r = x[_W], x[_W + 1], x[_W + 2]
    pd, qd, rd = xdot[_W], xdot[_W + 1], xdot[_W + 2]
    rx, ry, rz = P[P_RX], P[P_RY], P[P_RZ]
    # omega x r, omega x (omega x r), omega_dot x r
    cx = q * rz - r * ry
    cy = r * rx - p * rz
    cz = p * ry - q * rx
    fx = aux[_SF] + (qd * rz - rd * ry) + (q * cz - r * cy)
    fy = aux[_SF + 1] + (rd * rx - pd * rz) + (r * cx - p * cz)
    fz = aux[_SF + 2] + (pd * ry - qd * rx) + (p * cy - q * cx)
    sg, sa = P[P_SIG_G], P[P_SIG_A]
    out[0] = _quant_sat((1.0 + S[6]) * p + S[0] + sg * z[i], P[P_SAT_G], P[P_LSB_G])
    out[1] = _quant_sat((1.0 + S[7]) * q + S[1] + sg * z[i + 1], P[P_SAT_G], P[P_LSB_G])
    out[2] = _quant_sat((1.0 + S[8]) * r + S[2] + sg * z[i + 2], P[P_SAT_G], P[P_LSB_G])
    out[3] = _quant_sat((1.0 + S[9]) * fx + S[3] + sa * z[i + 3], P[P_SAT_A], P[P_LSB_A])
    out[4] = _quant_sat((1.0 + S[10]) * fy + S[4] + sa * z[i + 4], P[P_SAT_A], P[P_LSB_A])
    out[5] = _quant_sat((1.0 + S[11]) * fz + S[5] + sa * z[i + 5], P[P_SAT_A], P[P_LSB_A])
    for j in range(3):
        S[j] += P[P_RW_G] * z[i + 6 + j]
        S[3 + j] += P[P_RW_A] * z[i + 9 + j]


class Imu:
    """``measure(t_us, x, xdot, aux) -> ImuSample``; one instance per run (it holds the bias walk)."""

    def __init__(self, p: SensorParams, rng: np.random.Generator, rate_hz: float):
        self.rng = rng
        dt = 1.0 / rate_hz
        # per-run errors, drawn first and once
        self.gyro_bias = rng.normal(0.0, p.imu_gyro_bias_std, 3) if p.imu_gyro_bias_std > 0 else np.zeros(3)
        self.accel_bias = rng.normal(0.0, p.imu_accel_bias_std, 3) if p.imu_accel_bias_std > 0 else np.zeros(3)
        self.gyro_scale = rng.normal(0.0, p.imu_gyro_scale_std, 3) if p.imu_gyro_scale_std > 0 else np.zeros(3)
        self.accel_scale = (rng.normal(0.0, p.imu_accel_scale_std, 3) if p.imu_accel_scale_std > 0
                            else np.zeros(3))
        self.gyro_noise_std = p.imu_gyro_noise * math.sqrt(rate_hz)
        self.accel_noise_std = p.imu_accel_noise * math.sqrt(rate_hz)
        self._P = np.array([p.imu_pos_x, p.imu_pos_y, p.imu_pos_z, self.gyro_noise_std, self.accel_noise_std,
                            p.imu_gyro_bias_rw * math.sqrt(dt), p.imu_accel_bias_rw * math.sqrt(dt),
                            p.imu_gyro_range, p.imu_accel_range, p.imu_gyro_lsb, p.imu_accel_lsb])
        self._S = np.concatenate([self.gyro_bias, self.accel_bias, self.gyro_scale, self.accel_scale])
        self._z = Block(rng)
        self._out = np.empty(6, dtype=np.float32)

    @property
    def bias(self) -> tuple[np.ndarray, np.ndarray]:
        """Current (gyro, accel) biases including the random walk (truth, for records and tests)."""
        return self._S[0:3].copy(), self._S[3:6].copy()

    def measure(self, t_us: int, x: np.ndarray, xdot: np.ndarray, aux: np.ndarray) -> ImuSample:
        z = self._z
        i = z.take(N_DRAWS)
        imu_kernel(x, xdot, aux, self._P, self._S, z.buf, i, self._out)
        g0, g1, g2, a0, a1, a2 = self._out.tolist()
        return ImuSample(t_us, (g0, g1, g2), (a0, a1, a2))
