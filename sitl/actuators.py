"""The simulator's side of HIL_ACTUATOR_CONTROLS: the 16 controls -> the plant's input u (rad).

The channel map and travel constants are the autopilot's (``autopilot/actuators.py`` documents them; a test
checks the two copies agree: the simulator does not import the flight software).  Disarmed: the minimum
collective of the *plant* (``VehicleParams.collective_min``), no cyclic, rotors at speed.
"""

from __future__ import annotations

import math

import numpy as np

COLL_MIN = math.radians(-4.0)
COLL_MAX = math.radians(18.0)
CYC_MAX = math.radians(10.0)
DIFF_MAX = math.radians(11.0)

_CENTRE = (0.5 * (COLL_MAX + COLL_MIN), 0.0, 0.0, 0.0)
_HALF = (0.5 * (COLL_MAX - COLL_MIN), CYC_MAX, CYC_MAX, DIFF_MAX)


def decode_controls(controls, armed: bool, idle_collective: float, out: np.ndarray | None = None) -> np.ndarray:
    """The first four controls ([-1, 1], clipped) -> u = [theta_s0, theta_lc, theta_ls, theta_a0] (rad)."""
    u = np.empty(4) if out is None else out
    if not armed:
        u[0], u[1], u[2], u[3] = idle_collective, 0.0, 0.0, 0.0
        return u
    for i in range(4):
        c = float(controls[i])
        if not math.isfinite(c):
            c = 0.0
        c = 1.0 if c > 1.0 else (-1.0 if c < -1.0 else c)
        u[i] = _CENTRE[i] + c * _HALF[i]
    return u
