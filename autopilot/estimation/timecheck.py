"""Camera capture-time checks (the lesson of Ingenuity's sixth flight).

On Flight 6 one navigation-camera frame was lost and every later frame carried the capture time of
another frame; the filter fused each image at the wrong time, "corrected" phantom errors and the vehicle
oscillated.  A lost frame must therefore never shift the later stamps silently.  Three independent tests,
each counted separately:

1. Sequence (at arrival): stamps must increase by a whole number of frame periods (within
   ``tchk_period_tol`` frames).  A repeated stamp, a stamp that goes back, or a non-integer step is
   rejected; more than ``tchk_max_reject`` of them within ``tchk_window`` samples latch a fault.  A gap of
   k > 1 periods is a legitimately lost frame (counted as ``gaps``, accepted).  A gap longer than
   ``tchk_resync`` (camera lost over low texture or out of range) or re-enabling the camera restarts the
   references: that is a new stream, not a shifted one.
2. Latency (at arrival): arrival time (the newest IMU stamp when the sample is handled) minus capture
   stamp must stay within ``tchk_lat_tol`` frames of its running reference.  A stamp shifted by one frame
   changes it by one frame: such samples are rejected; ``tchk_lat_n`` in a row latch a fault.
3. IMU consistency (at fusion, filter state at the claimed mid-capture time): the raw flow contains the
   rotation of the camera over the true capture interval, and the pipeline's gyro integrals (if given)
   refer to it too.  For the claimed interval and for the same interval shifted by one frame either way,
   the residual (flow minus the filter's predicted translation minus the IMU rotation over that interval;
   pipeline gyro minus IMU integral) is normalised and summed over a sliding window of ``tchk_window``
   samples (a running mean is removed so slow estimate errors and a pipeline gyro offset cancel).  When a
   shifted hypothesis explains the window better than the claimed stamps by more than ``tchk_llr``
   (twice the log-likelihood ratio), the stamps are declared inconsistent with the IMU.  Without stamp
   errors the statistic is -D +- 2 sqrt(D) (D the window's separation between hypotheses), so exceeding
   40 is at least a 6.3-sigma event; with a one-frame error it grows as +D.

A latched fault rejects every later camera sample (the filter then coasts on IMU and rangefinder and its
health says so: a controlled landing is the flight software's answer, as on Flight 53); it clears only on
``reset``.
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np

from .params import EkfParams


class TimeCheckStatus(NamedTuple):
    enabled: bool
    fault: bool                  # latched: camera samples rejected
    fault_reason: str            # "" | "sequence" | "latency" | "imu_mismatch"
    fault_t_us: int              # when it latched: the newest IMU time as the latching sample was judged (-1 none)
    failures: int                # samples rejected by any time check
    dup: int
    out_of_order: int
    period: int
    latency: int
    imu_mismatch: int            # samples rejected because the IMU test has latched
    gaps: int                    # legitimate lost frames (accepted)
    restarts: int                # stream restarts (camera re-enabled, or a gap over tchk_resync)
    llr: float                   # current IMU-consistency statistic (shift vs claimed)
    latency_ref_s: float


class CameraTimeCheck:
    def __init__(self, params: EkfParams, enabled: bool = True) -> None:
        self.p = params
        self.enabled = enabled
        self.period_us = params.frame_period * 1e6
        n = int(params.tchk_window)
        self._win: deque[tuple[float, float, float]] = deque(maxlen=n)
        self._seq_fail: deque[int] = deque(maxlen=n)
        self._sums = np.zeros(3)
        self._offset: np.ndarray | None = None
        self.last_stamp: int | None = None
        self.lat_ref: float | None = None
        self.lat_run = 0
        self.fault_reason = ""
        self.fault_t_us = -1
        self.failures = self.dup = self.out_of_order = self.period = self.latency = 0
        self.imu_mismatch = self.gaps = self.restarts = 0
        self.llr = 0.0

    @property
    def fault(self) -> bool:
        return bool(self.fault_reason)

    def _latch(self, reason: str, t_us: int) -> None:
        if not self.fault_reason:
            self.fault_reason = reason
            self.fault_t_us = t_us

    def restart(self) -> None:
        """The camera stream starts again (re-enabled, or after a long gap): forget the sequence, latency
        and IMU-window references (a latched fault stays)."""
        self.restarts += 1
        self.last_stamp = None
        self.lat_ref = None
        self.lat_run = 0
        self._seq_fail.clear()
        self._win.clear()
        self._sums[:] = 0.0
        self._offset = None

    def on_arrival(self, stamp_us: int, arrival_us: int) -> bool:
        """Sequence and latency tests.  True if the sample may be used."""
        if not self.enabled:
            return True
        if self.fault:
            self.failures += 1
            if self.fault_reason == "imu_mismatch":
                self.imu_mismatch += 1
            return False
        ok = True
        if self.last_stamp is not None and abs(stamp_us - self.last_stamp) > self.p.tchk_resync * 1e6:
            self.restart()
        if self.last_stamp is not None:
            step = stamp_us - self.last_stamp
            if step == 0:
                self.dup += 1
                ok = False
            elif step < 0:
                self.out_of_order += 1
                ok = False
            else:
                k = round(step / self.period_us)
                if k < 1 or abs(step - k * self.period_us) > self.p.tchk_period_tol * self.period_us:
                    self.period += 1
                    ok = False
                elif k > 1:
                    self.gaps += k - 1
        self._seq_fail.append(0 if ok else 1)
        if not ok:
            self.failures += 1
            if sum(self._seq_fail) >= self.p.tchk_max_reject:
                self._latch("sequence", arrival_us)
            return False                    # a bad stamp neither advances the sequence nor the latency
        self.last_stamp = stamp_us
        lat = (arrival_us - stamp_us) * 1e-6
        if self.lat_ref is None:
            self.lat_ref = lat
        elif abs(lat - self.lat_ref) > self.p.tchk_lat_tol * self.p.frame_period:
            self.latency += 1
            self.failures += 1
            self.lat_run += 1
            if self.lat_run >= self.p.tchk_lat_n:
                self._latch("latency", arrival_us)
            return False
        else:
            self.lat_run = 0
            self.lat_ref += 0.05 * (lat - self.lat_ref)
        return True

    def on_fusion(self, resid: np.ndarray, t_us: int) -> bool:
        """IMU-consistency test.  ``resid`` (3, m): normalised residual vectors for the interval shifted by
        -1, 0, +1 frame (rows); ``t_us`` the filter's current time (its newest IMU sample: the fusion runs
        ``delay_horizon`` behind it), recorded as the latch time.  True if the sample may be fused."""
        if not self.enabled:
            return True
        if self.fault:
            self.failures += 1
            if self.fault_reason == "imu_mismatch":
                self.imu_mismatch += 1
            return False
        if self._offset is None:
            self._offset = resid[1].copy()
        self._offset += 0.1 * (resid[1] - self._offset)
        e = ((resid - self._offset) ** 2).sum(axis=1)
        if len(self._win) == self._win.maxlen:
            old = self._win[0]
            self._sums -= old
        self._win.append((float(e[0]), float(e[1]), float(e[2])))
        self._sums += e
        if len(self._win) == self._win.maxlen:
            self.llr = float(self._sums[1] - min(self._sums[0], self._sums[2]))
            if self.llr > self.p.tchk_llr:
                self._latch("imu_mismatch", t_us)
                self.failures += 1
                self.imu_mismatch += 1
                return False
        return True

    def snapshot(self) -> TimeCheckStatus:
        return TimeCheckStatus(self.enabled, self.fault, self.fault_reason, self.fault_t_us, self.failures,
                               self.dup, self.out_of_order, self.period, self.latency, self.imu_mismatch,
                               self.gaps, self.restarts, self.llr, float("nan") if self.lat_ref is None else self.lat_ref)
