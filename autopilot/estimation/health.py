"""Per-source counters, health judgement and the filter's status snapshot (``EstimatorStatus``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .timecheck import TimeCheckStatus

SOURCES = ("range", "flow", "tilt", "ground", "level")


class SourceStatus(NamedTuple):
    healthy: bool
    required: bool               # needed for overall health in the current phase
    samples: int                 # samples handled
    fused: int
    rejected: int                # innovation-gate rejects
    invalid: int                 # unusable samples (no return, low quality, geometry, too late, disabled)
    consecutive_rejects: int
    last_fused_us: int           # -1 never
    test_ratio: float            # last max |innovation| / (gate sqrt(S)); > 1 rejected
    resets: int                  # state resets to the measurement (rangefinder height)


class ImuStatus(NamedTuple):
    samples: int
    irregular_dt: int
    dropped: int


class EstimatorStatus(NamedTuple):
    t_us: int
    aligned: bool
    on_ground: bool
    camera_enabled: bool
    healthy: bool
    reasons: tuple[str, ...]     # why not healthy (empty when healthy)
    range: SourceStatus
    flow: SourceStatus
    tilt: SourceStatus
    ground: SourceStatus         # zero velocity / zero rate on the ground
    level: SourceStatus          # accelerometer leveling on the ground
    time_checks: TimeCheckStatus
    imu: ImuStatus
    cov_diag: np.ndarray         # (15,) error-state variances: dp, dv, dtheta, dbg, dba (SI)
    filter_t_us: int             # time of the delayed filter state (fusion horizon)
    # heading has no aiding source (no magnetometer, no landmarks): it is dead-reckoned from the reset yaw
    # on the gyro, its variance grows, and it is reported as unaided (PX4 EKF2 says the same of a yaw
    # without a magnetometer or GNSS yaw); the zero-rate aiding at rest observes the yaw-rate bias, not heading
    heading_aided: bool = False

    def innovation_rejects(self) -> dict[str, int]:
        """Innovation-gate rejects per source (plus camera samples rejected by the time checks)."""
        out = {name: getattr(self, name).rejected for name in SOURCES}
        out["flow_time"] = self.time_checks.failures
        return out

    def std(self) -> dict[str, float]:
        """1-sigma of position (horizontal, vertical), velocity, tilt and heading (SI, rad)."""
        d = np.sqrt(np.maximum(self.cov_diag, 0.0))
        return {"pos_h_m": float(np.hypot(d[0], d[1])), "pos_d_m": float(d[2]),
                "vel_m_s": float(np.linalg.norm(d[3:6])), "tilt_rad": float(np.hypot(d[6], d[7])),
                "heading_rad": float(d[8])}


class SourceCounters:
    """Mutable counters for one aiding source (inside the filter; snapshots go out as SourceStatus)."""

    __slots__ = ("samples", "fused", "rejected", "invalid", "consecutive", "last_fused_us", "ratio", "resets")

    def __init__(self) -> None:
        self.samples = self.fused = self.rejected = self.invalid = self.consecutive = self.resets = 0
        self.last_fused_us = -1
        self.ratio = 0.0

    def accept(self, t_us: int, ratio: float) -> None:
        self.fused += 1
        self.consecutive = 0
        self.last_fused_us = t_us
        self.ratio = ratio

    def reject(self, ratio: float) -> None:
        self.rejected += 1
        self.consecutive += 1
        self.ratio = ratio

    def healthy(self, t_us: int, since_us: int, timeout_s: float, rej_max: float) -> bool:
        last = max(self.last_fused_us, since_us)      # a source newly required gets its timeout to start
        return (t_us - last) <= timeout_s * 1e6 and self.consecutive < rej_max

    def snapshot(self, healthy: bool, required: bool) -> SourceStatus:
        return SourceStatus(healthy, required, self.samples, self.fused, self.rejected, self.invalid,
                            self.consecutive, self.last_fused_us, self.ratio, self.resets)
