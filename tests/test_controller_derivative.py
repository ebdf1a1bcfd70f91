"""Issue 6 item 1: the controllers apply what the margins tool models (nonlinear rate derivative, baseline
attitude integral).

The rate PID's derivative acts on the measured body rate (``alpha = PI_R(w_d - w) - kd s/(tau_d s + 1) w``
in ``design/loops.py``).  The test flies the nonlinear plant in hover with a non-zero ``rate_rp.kd``, injects a
multisine on the lateral cyclic (the ``roll`` loop break of the margins tool, plant input theta_lc, every
other loop closed) and measures the loop transfer L = -c1/theta_lc at each injected frequency; from it the
crossover frequency and the phase there.  Both are compared with the margins tool's roll-loop entry
(``loop_report``, the numbers of ``margins_report``'s ``loops["roll"]``) on the 13-state
(flapping) linearisation of the same plant, the model that matches it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.allocation import Allocator
from autopilot.control.base import Setpoint, VehicleState
from autopilot.control.design.analysis import loop_report
from autopilot.control.design.loops import loop_transfer, plant_system
from autopilot.control.gains import override_gains
from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.hover_model import HoverModel
from sitl import params
from sitl.analysis.linearize import linearize
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant, quat_to_dcm

DT_CTRL, DT_PHYS = 0.002, 0.001
KD, TAU_D = 0.2, 0.02           # s, s: rate_rp derivative, ~6 deg of phase lead at the crossover
W0 = 0.5                        # rad/s: multisine base frequency (window 2 pi / W0 = 12.6 s)
T_SETTLE = 6.0                  # s before the analysis window
AMP = math.radians(0.3)         # rad, total multisine amplitude on theta_lc (linear region)
TOL_CROSSOVER = 0.03            # relative
TOL_PHASE_DEG = 2.0             # deg: the flight has half a sample of ZOH delay, the model one sample (Pade)


def truth(x: np.ndarray) -> VehicleState:
    R = quat_to_dcm(x[3:7])
    return VehicleState(position=x[0:3].copy(), velocity=R @ x[7:10], quaternion=x[3:7].copy(),
                        rates=x[10:13].copy())


def flight_loop_response(gains, w: np.ndarray, channel: int = 1, controller: str = "nonlinear") -> np.ndarray:
    """L(jw) measured in flight at the plant input ``channel`` (negative-feedback convention)."""
    v, e = params.load("ingenuity")
    plant = Plant(v, e)
    x = plant.hover_state(3.0, trim_hover(v, e))
    ctrl = make_controller(controller, HoverModel.load("ingenuity"), gains)
    sp = Setpoint(position=np.array([0.0, 0.0, -3.0]))
    n = int(round((T_SETTLE + 2 * math.pi / W0) / DT_CTRL))
    t = np.arange(n) * DT_CTRL
    phase = 1.3 * np.arange(len(w))   # spread phases: lower crest factor
    c, th = np.empty(n), np.empty(n)
    u = np.empty(4)
    buf = np.empty_like(x)
    for k in range(n):
        cmd = ctrl.step(truth(x), sp, DT_CTRL)
        u[:] = cmd.u
        u[channel] += AMP / len(w) * float(np.sum(np.sin(w * t[k] + phase)))
        c[k], th[k] = cmd.u[channel], u[channel]
        for j in range(2):
            x = plant.step(x, u, t[k] + j * DT_PHYS, DT_PHYS, buf).copy()
    win = t >= T_SETTLE - 1e-9
    basis = np.exp(-1j * np.outer(w, t[win]))      # whole periods of every line: no leakage
    return -(basis @ c[win]) / (basis @ th[win])


def crossover_and_phase(w: np.ndarray, L: np.ndarray) -> tuple[float, float]:
    """|L| = 1 by log-log interpolation between the bracketing lines; the phase (deg) there."""
    mag = np.log(np.abs(L))
    i = int(np.nonzero((mag[:-1] > 0) & (mag[1:] <= 0))[0][0])
    f = mag[i] / (mag[i] - mag[i + 1])
    wc = math.exp((1 - f) * math.log(w[i]) + f * math.log(w[i + 1]))
    ph = np.degrees(np.unwrap(np.angle(L)))
    return wc, float((1 - f) * ph[i] + f * ph[i + 1])


@pytest.fixture(scope="module")
def setup():
    v, e = params.load("ingenuity")
    design = HoverModel.load("ingenuity")
    truth_model = HoverModel.from_dict(linearize(v, e, flapping=True).to_dict(), "ingenuity")
    base = default_gains("nonlinear")
    gains = override_gains(base, [f"rate_rp.kd={KD}", f"rate_rp.tau_d={TAU_D}"])
    # the margins tool's roll-loop entry (``margins_report(...)["loops"]["roll"]``, without the multiloop part)
    roll = loop_report(design, "nonlinear", "roll", gains=gains, analysed=truth_model)
    return design, truth_model, base, gains, roll


def test_rate_derivative_flies_and_matches_the_margins_tool(setup):
    design, truth_model, base, gains, roll = setup
    assert roll["closed_loop_stable"]
    wc_pred = roll["crossover_rad_s"]
    # lines of the multisine bracketing the predicted crossover
    k = np.arange(math.floor(0.8 * wc_pred / W0), math.ceil(1.25 * wc_pred / W0) + 1)
    w = W0 * k
    L = flight_loop_response(gains, w)
    wc, ph = crossover_and_phase(w, L)
    pm_flight = 180.0 + ph
    assert wc == pytest.approx(wc_pred, rel=TOL_CROSSOVER), (wc, wc_pred)
    assert pm_flight == pytest.approx(roll["phase_margin_deg"], abs=TOL_PHASE_DEG), (pm_flight, roll)

    # the whole measured response, line by line, against the linear prediction
    Lp_d = loop_transfer(design, "nonlinear", gains, "roll", plant=plant_system(truth_model))
    pred = np.array([complex(np.squeeze(Lp_d(1j * x))) for x in w])
    assert np.allclose(np.abs(L / pred), 1.0, atol=0.02)
    assert np.all(np.abs(np.degrees(np.angle(L / pred))) < TOL_PHASE_DEG)

    # discriminating: the same flight does not match the loop *without* the derivative (what flew before
    # the fix would have been kd = 0 whatever the gains said)
    Lp_0 = loop_transfer(design, "nonlinear", base, "roll", plant=plant_system(truth_model))
    pred0 = np.array([complex(np.squeeze(Lp_0(1j * x))) for x in w])
    assert np.max(np.abs(np.degrees(np.angle(L / pred0)))) > 2.0 * TOL_PHASE_DEG


def test_derivative_gain_changes_the_command_by_the_filtered_rate_difference():
    """One step apart, with the same error, the rate PID's output differs by kd * dw / (tau_d + dt)."""
    model = HoverModel.load("ingenuity")
    base = default_gains("nonlinear")
    g = override_gains(base, [f"rate_rp.kd={KD}", f"rate_rp.tau_d={TAU_D}"])
    st0 = truth(Plant(*params.load("ingenuity")).hover_state(3.0))
    sp = Setpoint(position=np.array([0.0, 0.0, -3.0]))
    st1 = VehicleState(st0.position, st0.velocity, st0.quaternion, np.array([0.01, 0.0, 0.0]))
    out = []
    for gains in (base, g):
        c = make_controller("nonlinear", model, gains)
        c.step(st0, sp, DT_CTRL)
        out.append(c.step(st1, sp, DT_CTRL).u)
    du = out[1] - out[0]
    # backward-Euler filtered difference of the measured roll rate, against the rate change
    dalpha = -KD * 0.01 / (TAU_D + DT_CTRL)
    al = Allocator(model)
    expect = al.M_cyc_inv @ np.array([model.inertia[0] * dalpha, 0.0])
    assert du[1:3] == pytest.approx(expect, rel=1e-9, abs=1e-15)
    assert du[1] < 0 and du[0] == 0.0 and du[3] == 0.0


def test_baseline_attitude_integral_flies_as_the_margins_tool_models(setup):
    """The baseline's roll PID integrates its angle error when ki != 0; ``design/loops.py`` used to model the
    attitude loops as PD whatever ki said (fixed there).  Flight vs the margins tool, as above."""
    design, truth_model = setup[0], setup[1]
    base = default_gains("baseline")
    gains = override_gains(base, ["roll.ki=40"])
    roll = loop_report(design, "baseline", "roll", gains=gains, analysed=truth_model)
    wc_pred = roll["crossover_rad_s"]
    w = W0 * np.arange(math.floor(0.8 * wc_pred / W0), math.ceil(1.25 * wc_pred / W0) + 1)
    L = flight_loop_response(gains, w, controller="baseline")
    wc, ph = crossover_and_phase(w, L)
    assert wc == pytest.approx(wc_pred, rel=TOL_CROSSOVER), (wc, wc_pred)
    assert 180.0 + ph == pytest.approx(roll["phase_margin_deg"], abs=TOL_PHASE_DEG)
    # the PD-only model (what the tool computed before: the same as ki = 0) misses the flight
    Lp_0 = loop_transfer(design, "baseline", base, "roll", plant=plant_system(truth_model))
    pred0 = np.array([complex(np.squeeze(Lp_0(1j * x))) for x in w])
    assert np.max(np.abs(np.abs(L / pred0) - 1.0)) > 0.05
