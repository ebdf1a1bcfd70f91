"""Touchdown detection on the estimate (``TouchdownDetector``).

On the ground when, for LAND_DET_TIME, the estimate's vertical speed is below LAND_DET_VZ, its z has not
descended by more than ``TOUCHDOWN_DESCENT`` and the thrust demand (from the commanded collective) is below
LAND_DET_THR of hover.  The land task asks it in its final phase; every other flying task asks it while the
estimate is within ``TOUCHDOWN_NEAR`` of the resting height, so a vehicle pushed onto the ground by any target
(a setpoint below the ground, a descending velocity) disarms as after a landing.
"""

from __future__ import annotations

TOUCHDOWN_DESCENT = 0.05   # m: "not descending" over the detection window
TOUCHDOWN_NEAR = 0.3       # m: outside the landing, detection runs below this height above the resting height


class TouchdownDetector:
    def __init__(self) -> None:
        self.t0: float | None = None
        self.z0 = 0.0

    def reset(self) -> None:
        self.t0 = None

    def update(self, t: float, z: float, vz: float, tf: float | None, params, allowed: bool = True) -> bool:
        """True once the touchdown conditions have held for LAND_DET_TIME (``allowed`` False resets)."""
        P = params
        ok = allowed and abs(vz) < P.land_detect_vz and (tf is None or tf < P.land_detect_thrust)
        if not ok:
            self.t0 = None
            return False
        if self.t0 is None or z > self.z0 + TOUCHDOWN_DESCENT:
            self.t0, self.z0 = t, z
            return False
        return t - self.t0 >= P.land_detect_time
