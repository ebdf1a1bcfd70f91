"""Issue 6 item 2: the nonlinear controller's vertical velocity integrator is held while the collective saturates.

A vehicle whose collective range ends just above its hover trim (plant and controller model agree on the
limit, so the allocation reports the saturation) is asked to climb 10 m: it can climb only slowly, the
collective sits at its limit for seconds, and the velocity error persists.  Without the hold the integrator
stores that error and the vehicle overshoots the target height when the demand is released; with it the
overshoot stays small.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.control.base import Setpoint, VehicleState
from autopilot.control.nonlinear import NonlinearController
from autopilot.hover_model import HoverModel
from sitl import params
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant, quat_to_dcm

COLLECTIVE_MAX = 0.175   # rad; hover trim is 0.164 rad, the nominal limit 0.314 rad
H0, H1 = 3.0, 13.0       # m: climb demand
DURATION = 30.0          # s


def truth(x: np.ndarray) -> VehicleState:
    R = quat_to_dcm(x[3:7])
    return VehicleState(position=x[0:3].copy(), velocity=R @ x[7:10], quaternion=x[3:7].copy(),
                        rates=x[10:13].copy())


class NoHold(NonlinearController):
    vertical_hold = False


def climb(cls) -> tuple[np.ndarray, float]:
    """Height history (m) and the time (s) spent with the collective saturated."""
    v, e = params.load("ingenuity")
    v = dataclasses.replace(v, collective_max=COLLECTIVE_MAX)
    model = dataclasses.replace(HoverModel.load("ingenuity"), collective_limits=(v.collective_min, COLLECTIVE_MAX))
    ctrl = cls(model)
    plant = Plant(v, e)
    x = plant.hover_state(H0, trim_hover(v, e))
    buf = np.empty_like(x)
    sp = Setpoint(position=np.array([0.0, 0.0, -H1]))
    n = int(round(DURATION / 0.002))
    h = np.empty(n)
    n_sat = 0
    for k in range(n):
        cmd = ctrl.step(truth(x), sp, 0.002)
        n_sat += bool(cmd.saturated[0])
        assert cmd.u[0] <= COLLECTIVE_MAX
        for j in range(2):
            x = plant.step(x, cmd.u, k * 0.002 + j * 0.001, 0.001, buf).copy()
        h[k] = -x[2]
    return h, n_sat * 0.002


@pytest.fixture(scope="module")
def flights():
    return {"hold": climb(NonlinearController), "no_hold": climb(NoHold)}


def test_vertical_integrator_hold_bounds_the_overshoot_after_a_saturated_climb(flights):
    h_hold, sat_hold = flights["hold"]
    h_free, sat_free = flights["no_hold"]
    assert sat_hold > 3.0 and sat_free > 3.0            # the demand really was beyond the collective
    over_hold = h_hold.max() - H1
    over_free = h_free.max() - H1
    assert over_hold < 0.015 * (H1 - H0)                # < 1.5 % of the 10 m climb (measured 0.08 m)
    assert over_free > 3.0 * over_hold                  # windup without the hold (measured 0.43 m)
    assert sat_free > sat_hold                          # the wound-up integrator also keeps it saturated
    assert abs(h_hold[-1] - H1) < 0.01                  # and both still settle on the target
    assert abs(h_free[-1] - H1) < 0.01
