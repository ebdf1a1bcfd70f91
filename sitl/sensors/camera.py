"""Downward navigation camera as a feature-tracking front end that delivers integrated optical flow.

Output: ``autopilot.inputs.FlowSample`` per frame (MAVLink HIL_OPTICAL_FLOW convention), i.e. flow angles,
not velocities: the filter divides by its own height to get velocity, so the velocity noise grows with
height while the flow noise does not (below).

Frames: captured every ``cam_period_ticks`` control ticks (default 17 x 2 ms = 34 ms, 29.4 Hz: 30 Hz is not a
whole number of 2 ms control periods), exposure treated as instantaneous at the capture tick.  A frame's sample
*arrives* ``round(cam_latency_s x control rate)`` ticks after capture (default 17: one frame period) and
carries its capture time ``t_us`` (the end of the integration interval) as stamped by the pipeline.

Flow model (geometric, two frames, flat ground z = 0): the camera sits at ``r`` (``cam_pos_*``, body FRD)
looking along body +z.  The ground point G on frame 1's boresight is found in frame 2's camera (= body)
axes, d = R2^T (G - c2), and the integrated flow is that feature's angular displacement in the image:

    flow_x = atan2(d_y, d_z),   flow_y = -atan2(d_x, d_z)        (rad over the frame interval)

Signs (MAVLink; checked in the tests): a right-handed rotation about body x by a small angle a gives
d = (0, sin a, cos a), flow_x = +a, and about y, flow_y = +a: pure rotation gives flow = integrated gyro.
Translation along +body y by v dt at height h gives d = (0, -v dt, h), flow_x = -v dt / h; along +body x,
flow_y = +v dt / h.  So, for small motion, flow_x ~ gyro_x - v_y dt / h and flow_y ~ gyro_y + v_x dt / h
(h the slant range along the boresight), and the derotated flow (flow - gyro) is the translational part.
``gyro_x/y/z`` is the pipeline's integrated body rotation over the stamped interval: the rotation vector of
q1^-1 q2 (body frame), plus the gyro's white noise integrated over the frame (``cam_gyro_noise``; the
pipeline's gyro bias is taken as calibrated out).

Noise: each tracked feature's position has ``cam_pixel_noise`` px of noise in both frames, so the mean flow of
N features has std sqrt(2) px_noise IFOV / sqrt(N) per axis per frame (0.15 mrad, 6.5 mrad/s of flow rate at
30 Hz for 0.3 px, 3.6 mrad/px, 50 features: 0.02 m/s of velocity at 3 m, 0.065 m/s at 10 m).

Quality: 0 (flow values 0, meaningless) unless both frames of the pair see the ground within
[``cam_min_range_m``, ``cam_max_range_m``] (slant range along the boresight), tilt <= ``cam_max_tilt`` and at
least ``cam_min_features`` trackable features; otherwise round(255 N / cam_features), at least 1.  N is
``cam_features`` except over low-texture ground: during [``cam_low_texture_start_s``, ``_end_s``) and/or
with the boresight ground point inside the patch (``cam_low_texture_north_m``, ``_east_m``, ``_radius_m``),
where it is ``cam_low_texture_features``.

Flight-6 fault (``cam_timestamp_fault_at_s``, NaN = off): the first frame captured at or after that time is
lost in the pipeline (never delivered; the next frame is tracked against the one before it, so its flow
spans two frame periods), and every later frame is stamped with the capture time of the frame before it,
with the gyro integrated over that (wrong) stamped interval: image and stamp/gyro disagree by one frame from
then on, as on Ingenuity's sixth flight.  ``integration_us`` is always the difference of consecutive stamps,
as the pipeline computes it.

Flight-53 fault (``cam_desync_at_s``, NaN = off): images and IMU fall out of sync.  From that time the pipeline
stamps frames on a clock of its own that has lost its synchronisation to the IMU clock and runs slow by
``cam_desync_rate`` (s/s; e.g. a frame counter at a nominal period 1 % off the true one): a frame captured at
t is stamped t - rate (t - t_desync), a stamp offset that grows steadily (10 ms/s at 0.01), and the
pipeline's gyro integrals are taken over the stamped interval on the IMU's clock (the body poses of the
nearest control ticks): the images move against the IMU data they are paired with more every frame.  A
growing offset rather than a step: a step of k frames is a one-off jump the sequence check sees at once,
while a drift passes the sequence test (each step within ``tchk_period_tol`` of a whole frame) and the
latency test (its reference follows a slow drift: at 1 % it lags ~6.5 ms behind, inside 0.4 frames), and is
caught only by the image/IMU consistency test once the offset is of the order of a frame (``flight53``: 49 ms,
4.9 s after the start) -- what "images and IMU data out of sync" means.  No frame is lost; the draws are the
same as without the fault.
"""

from __future__ import annotations

import math
from collections import deque
from typing import NamedTuple

import numpy as np
from numba import njit

from autopilot.inputs import FlowSample

from ..model import quat_to_dcm
from ._random import Block
from .params import SensorParams

N_DRAWS = 5  # normals per processed frame: flow x, y, gyro x, y, z (drawn whatever the quality)


@njit(cache=True)
def frame_geometry(x, rx, ry, rz, out):
    """Boresight of a camera at body offset r looking along body +z: out = [slant range to z = 0 (NaN if the
    boresight misses the ground), cos(tilt), ground point north, ground point east]."""
    R = np.empty((3, 3))
    quat_to_dcm(x[3], x[4], x[5], x[6], R)
    cz = x[2] + R[2, 0] * rx + R[2, 1] * ry + R[2, 2] * rz
    b = R[2, 2]
    out[1] = b
    if b <= 1e-9 or cz >= 0.0:
        out[0] = math.nan
        out[2] = math.nan
        out[3] = math.nan
        return
    s = -cz / b
    out[0] = s
    out[2] = x[0] + R[0, 0] * rx + R[0, 1] * ry + R[0, 2] * rz + s * R[0, 2]
    out[3] = x[1] + R[1, 0] * rx + R[1, 1] * ry + R[1, 2] * rz + s * R[1, 2]


@njit(cache=True)
def flow_kernel(x1, x2, rx, ry, rz, out):
    """Image flow (rad, MAVLink convention) of frame 1's boresight ground point seen from frame 2:
    out[0] = flow_x, out[1] = flow_y.  x1, x2: plant states (position, quaternion) at the two captures."""
    R1 = np.empty((3, 3))
    R2 = np.empty((3, 3))
    quat_to_dcm(x1[3], x1[4], x1[5], x1[6], R1)
    quat_to_dcm(x2[3], x2[4], x2[5], x2[6], R2)
    c1 = np.empty(3)
    c2 = np.empty(3)
    for i in range(3):
        c1[i] = x1[i] + R1[i, 0] * rx + R1[i, 1] * ry + R1[i, 2] * rz
        c2[i] = x2[i] + R2[i, 0] * rx + R2[i, 1] * ry + R2[i, 2] * rz
    s = -c1[2] / R1[2, 2]
    gx = c1[0] + s * R1[0, 2] - c2[0]
    gy = c1[1] + s * R1[1, 2] - c2[1]
    gz = c1[2] + s * R1[2, 2] - c2[2]
    dx = R2[0, 0] * gx + R2[1, 0] * gy + R2[2, 0] * gz
    dy = R2[0, 1] * gx + R2[1, 1] * gy + R2[2, 1] * gz
    dz = R2[0, 2] * gx + R2[1, 2] * gy + R2[2, 2] * gz
    out[0] = math.atan2(dy, dz)
    out[1] = -math.atan2(dx, dz)


@njit(cache=True)
def relative_rotvec(x1, x2, out):
    """Rotation vector (rad, body axes of frame 1) of q1^-1 q2: the body rotation from capture 1 to 2."""
    w1, a1, b1, c1 = x1[3], x1[4], x1[5], x1[6]
    w2, a2, b2, c2 = x2[3], x2[4], x2[5], x2[6]
    w = w1 * w2 + a1 * a2 + b1 * b2 + c1 * c2
    vx = w1 * a2 - w2 * a1 - b1 * c2 + c1 * b2
    vy = w1 * b2 - w2 * b1 - c1 * a2 + a1 * c2
    vz = w1 * c2 - w2 * c1 - a1 * b2 + b1 * a2
    if w < 0.0:
        w, vx, vy, vz = -w, -vx, -vy, -vz
    n = math.sqrt(vx * vx + vy * vy + vz * vz)
    k = 2.0 if n < 1e-12 else 2.0 * math.atan2(n, w) / n
    out[0] = k * vx
    out[1] = k * vy
    out[2] = k * vz


class _Frame(NamedTuple):
    t_us: int
    pose: np.ndarray   # plant state x[0:7] at capture (position NED, quaternion body->NED)
    ok: bool           # ground in range, tilt within the limit, enough features
    features: float


class Camera:
    """``update(k, t_us, x) -> list[FlowSample]``: call at every control tick k (t_us its time); captures a
    frame when due and returns the samples that *arrive* at this tick (usually none)."""

    def __init__(self, p: SensorParams, rng: np.random.Generator, control_rate_hz: float):
        self.rng = rng
        self.p = p
        self.period = int(p.cam_period_ticks)
        self.period_s = self.period / control_rate_hz
        self.latency_ticks = int(round(p.cam_latency_s * control_rate_hz))
        self._r = (p.cam_pos_x, p.cam_pos_y, p.cam_pos_z)
        self._cos_max_tilt = math.cos(p.cam_max_tilt)
        fault = p.cam_timestamp_fault_at_s
        self._fault_at_us = None if math.isnan(fault) else int(round(fault * 1e6))
        lo, hi = p.cam_low_texture_start_s, p.cam_low_texture_end_s
        self._low_window = (None if math.isnan(lo) and math.isnan(hi)
                            else (-math.inf if math.isnan(lo) else lo, math.inf if math.isnan(hi) else hi))
        self._gyro_std = p.cam_gyro_noise * math.sqrt(self.period_s)
        self._flow_px = math.sqrt(2.0) * p.cam_pixel_noise * p.cam_ifov
        self.faulted = False
        self.frames_lost = 0
        ds = p.cam_desync_at_s             # Flight-53 desync: poses per tick from just before it (stamp lookup)
        self._desync_at_us = None if math.isnan(ds) else int(round(ds * 1e6))
        self._desync_rate = p.cam_desync_rate
        self._tick_us = 1e6 / control_rate_hz
        self._hist: deque[np.ndarray] = deque(maxlen=4096)
        self._hist_n = 0                   # poses appended (the first at tick _hist_k0)
        self._hist_k0 = 0
        self._queue: deque[tuple[int, FlowSample]] = deque()
        self._ref: _Frame | None = None      # the frame the next one is tracked against
        self._cap1: _Frame | None = None     # the last captured frame (lost or not)
        self._cap2: _Frame | None = None     # the one before
        self._last_stamp = 0
        self._geo = np.empty(4)
        self._flow = np.empty(2)
        self._rot = np.empty(3)
        self._out = np.empty(5, dtype=np.float32)
        self._z = Block(rng)

    def flow_noise_std(self, features: float) -> float:
        """Per-axis std (rad) of one frame's integrated flow with ``features`` tracked features."""
        return self._flow_px / math.sqrt(features)

    def update(self, k: int, t_us: int, x: np.ndarray) -> list[FlowSample]:
        if self._desync_at_us is not None and t_us >= self._desync_at_us - 4 * self.period * self._tick_us:
            if not self._hist_n:
                self._hist_k0 = k
            self._hist.append(x[0:7].copy())
            self._hist_n += 1
        if k % self.period == 0:
            self._capture(k, t_us, x)
        q = self._queue
        if q and q[0][0] <= k:
            out = []
            while q and q[0][0] <= k:
                out.append(q.popleft()[1])
            return out
        return []

    def _features_at(self, t: float, north: float, east: float) -> float:
        p = self.p
        w = self._low_window
        if w is not None and w[0] <= t < w[1]:
            return p.cam_low_texture_features
        if p.cam_low_texture_radius_m > 0.0 and math.isfinite(north):
            if math.hypot(north - p.cam_low_texture_north_m, east - p.cam_low_texture_east_m) <= \
                    p.cam_low_texture_radius_m:
                return p.cam_low_texture_features
        return p.cam_features

    def _pose_at(self, k0: int, t_us: int) -> np.ndarray:
        """Desync: the body pose at the control tick nearest ``t_us`` (capture tick ``k0`` at the stamp
        t_k0), from the per-tick history (clamped to what it holds)."""
        h = self._hist
        dk = int(round((t_us - self._cap_t_us) / self._tick_us))
        i = (k0 + dk) - (self._hist_k0 + self._hist_n - len(h))
        return h[min(max(i, 0), len(h) - 1)]

    def _frame(self, t_us: int, x: np.ndarray) -> _Frame:
        g = self._geo
        frame_geometry(x, self._r[0], self._r[1], self._r[2], g)
        p = self.p
        n = self._features_at(t_us * 1e-6, g[2], g[3])
        ok = bool(p.cam_min_range_m <= g[0] <= p.cam_max_range_m and g[1] >= self._cos_max_tilt
                  and n >= p.cam_min_features)
        return _Frame(t_us, x[0:7].copy(), ok, n)

    def _capture(self, k: int, t_us: int, x: np.ndarray) -> None:
        frame = self._frame(t_us, x)
        prev1, prev2 = self._cap1, self._cap2
        self._cap2, self._cap1 = prev1, frame
        if not self.faulted and self._fault_at_us is not None and t_us >= self._fault_at_us:
            self.faulted = True
            self.frames_lost += 1
            return  # lost in the pipeline: never delivered, the next frame is tracked against self._ref
        ref = self._ref
        self._ref = frame
        if ref is None:
            self._last_stamp = t_us
            return
        if self.faulted and prev1 is not None:
            stamp = prev1.t_us  # the previous frame's capture time ...
            g_from = prev2 if prev2 is not None else prev1
            g_to = prev1        # ... and the gyro over that (stamped) interval
            p_from, p_to = g_from.pose, g_to.pose
        elif self._desync_at_us is not None and t_us >= self._desync_at_us:
            # Flight 53: stamped on the drifting clock, gyro over the stamped interval (IMU time)
            stamp = t_us - int(round(self._desync_rate * (t_us - self._desync_at_us)))
            self._cap_t_us = t_us
            p_from, p_to = self._pose_at(k, self._last_stamp), self._pose_at(k, stamp)
        else:
            stamp = t_us
            p_from, p_to = ref.pose, frame.pose
        integ = stamp - self._last_stamp
        self._last_stamp = stamp
        i = self._z.take(N_DRAWS)
        z = self._z.buf
        relative_rotvec(p_from, p_to, self._rot)
        out = self._out
        ok = ref.ok and frame.ok
        n = min(ref.features, frame.features)
        if ok:
            flow_kernel(ref.pose, frame.pose, self._r[0], self._r[1], self._r[2], self._flow)
            s = self._flow_px / math.sqrt(n)
            out[0] = self._flow[0] + s * z[i]
            out[1] = self._flow[1] + s * z[i + 1]
            quality = max(1, min(255, int(round(255.0 * n / self.p.cam_features))))
        else:
            out[0] = out[1] = 0.0
            quality = 0
        gs = self._gyro_std
        out[2] = self._rot[0] + gs * z[i + 2]
        out[3] = self._rot[1] + gs * z[i + 3]
        out[4] = self._rot[2] + gs * z[i + 4]
        fx, fy, gx, gy, gz = out.tolist()
        self._queue.append((k + self.latency_ticks, FlowSample(stamp, integ, fx, fy, gx, gy, gz, quality, -1.0)))
