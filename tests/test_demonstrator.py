"""Issue 6 item 6: the demonstrator vehicle (``--vehicle demonstrator``: 0.765 kg, cyclic on the lower rotor
only) flown closed loop by both controllers; what it achieves is stated in docs/demonstrator.md.

* hover-steps: both controllers meet the thesis figures Ingenuity meets (overshoot <= 15 %, 2 % settling
  <= 8 s on every axis, no saturation, final error < 2 cm);
* complex-gust, nonlinear controller: rms <= 0.15 m, error in the gust <= 0.5 m, final <= 0.1 m, landed --
  but the take-off climb overshoots the 2 % band and is not settled when the next move starts (the
  settling metric reports inf): that shortfall is asserted, with its size, so the document stays true;
* complex-gust, baseline: stable and landed, but the gust error is several metres (slow test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.scenarios import build
from sitl.scenarios.run import SETTLE_BAND, _axis_series, run_scenario

VEHICLE = "demonstrator"


@pytest.fixture(scope="module")
def flights():
    cache = {}

    def get(name, controller):
        if (name, controller) not in cache:
            cache[(name, controller)] = run_scenario(name, controller, VEHICLE)
        return cache[(name, controller)]

    return get


@pytest.mark.parametrize("controller", ["nonlinear", "baseline"])
def test_demonstrator_hover_steps_meet_the_thesis_figures(flights, controller):
    r = flights("hover-steps", controller)
    assert r["stable"], r["reason"]
    for axis in ("n", "e", "d", "yaw"):
        assert r["overshoot_pct"][axis] <= 15.0, (axis, r["overshoot_pct"])
        assert r["settling_time_s"][axis] <= 8.0, (axis, r["settling_time_s"])
    assert r["saturation_fraction"] == 0.0 and r["warnings"] == []
    assert r["final_error_m"] < 0.02
    log = r["_log"]
    for t, k, target in ((11.9, 0, 1.0), (21.9, 1, 1.0), (31.9, 2, -4.0)):
        assert abs(log.state[int(t * 500), k] - target) < 0.02


def _takeoff_climb(r):
    """(overshoot % of the climb, time s after the climb starts when the height enters the 2 % band for
    good before the gust) of the complex-gust take-off climb."""
    sc = build("complex-gust", -0.2)
    mv = next(m for m in sc.trajectory.moves(sc.duration) if m.axis == "d")
    log = r["_log"]
    y, _ = _axis_series(log, "d")
    t = log.t
    amp = mv.end - mv.start
    win = (t >= mv.t0) & (t < 42.0)                 # until the gust: the height target stays mv.end
    yy, tt = y[win], t[win]
    over = max(0.0, float(np.max(np.sign(amp) * (yy - mv.end)))) / abs(amp) * 100.0
    outside = np.nonzero(np.abs(yy - mv.end) > SETTLE_BAND * abs(amp))[0]
    return over, float(tt[outside[-1] + 1] - mv.t0), mv


def test_demonstrator_complex_gust_nonlinear(flights):
    r = flights("complex-gust", "nonlinear")
    assert r["stable"] and r["landed"] and r["warnings"] == []
    assert r["rms_error_m"] <= 0.15
    assert r["max_error_gust_m"] <= 0.5
    assert r["final_error_m"] <= 0.1
    assert r["saturation_fraction"] == 0.0
    # the shortfall: the take-off climb overshoots by ~3 % and settles ~8.5 s after it starts, after the
    # next move has begun (the metric's window), so "settling_time_s" reports the height as unsettled
    assert r["settling_time_s"]["d"] == math.inf
    over, settle, mv = _takeoff_climb(r)
    assert 2.0 < over < 5.0, over
    assert mv.window_end - mv.t0 < settle < 10.0, settle


@pytest.mark.slow
def test_demonstrator_complex_gust_baseline_degradation_is_quantified(flights):
    nl, bl = flights("complex-gust", "nonlinear"), flights("complex-gust", "baseline")
    assert bl["stable"] and bl["landed"] and bl["warnings"] == []
    assert bl["final_error_m"] <= 0.1
    # the 10 m/s gust pushes the baseline metres off the path (Ingenuity: 1.8 m)
    assert 3.0 < bl["max_error_gust_m"] < 8.0 and bl["max_error_gust_m"] > 5 * nl["max_error_gust_m"]
    assert bl["rms_error_m"] > 5 * nl["rms_error_m"]
