"""The flight software's actuator outputs on the HIL link (HIL_ACTUATOR_CONTROLS.controls[0..15]).

Channel map (PX4 simulator convention: a servo channel in [-1, 1] over its travel, a motor in [0, 1], all
zero when disarmed; ``reference/px4-simulator-api.md``):

| ch | what | scaling |
|---|---|---|
| 0 | symmetric collective theta_s0 | [-1, 1] over [COLL_MIN, COLL_MAX] = [-4, 18] deg |
| 1 | lateral cyclic theta_lc (> 0 rolls right) | [-1, 1] over +-CYC_MAX = +-10 deg |
| 2 | longitudinal cyclic theta_ls (> 0 pitches nose up) | [-1, 1] over +-CYC_MAX |
| 3 | differential collective theta_a0 (> 0 yaws right) | [-1, 1] over +-DIFF_MAX = +-11 deg |
| 4, 5 | upper, lower rotor speed | [0, 1] of the set speed (1 when armed; the plant holds speed) |
| 6-15 | unused | 0 |

The travel constants are the link's, fixed (the vehicle's documented swashplate travel), not the tuned
model's limits, so a plant flown with other limits still reads the same commands.  Values beyond the travel
are clipped to [-1, 1].  Disarmed: every channel 0 and ``mode`` without MAV_MODE_FLAG_SAFETY_ARMED (128);
the simulator then holds the minimum collective with the rotors at speed.  The simulator's decoder
(``sitl/actuators.py``) carries the same constants; a test checks they agree.
"""

from __future__ import annotations

import math

import numpy as np

COLL_MIN = math.radians(-4.0)
COLL_MAX = math.radians(18.0)
CYC_MAX = math.radians(10.0)
DIFF_MAX = math.radians(11.0)
N_CONTROLS = 16

_CENTRE = (0.5 * (COLL_MAX + COLL_MIN), 0.0, 0.0, 0.0)
_HALF = (0.5 * (COLL_MAX - COLL_MIN), CYC_MAX, CYC_MAX, DIFF_MAX)


def _f32(v: float) -> float:
    return float(np.float32(v))


def encode_controls(u, armed: bool) -> list[float]:
    """u = [theta_s0, theta_lc, theta_ls, theta_a0] (rad) -> the 16 HIL controls (float32 values)."""
    out = [0.0] * N_CONTROLS
    if not armed:
        return out
    for i in range(4):
        c = (float(u[i]) - _CENTRE[i]) / _HALF[i]
        out[i] = _f32(1.0 if c > 1.0 else (-1.0 if c < -1.0 else c))
    out[4] = out[5] = 1.0
    return out
