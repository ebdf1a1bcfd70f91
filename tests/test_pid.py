"""Tests for autopilot.control.pid: closed-form responses, anti-windup, limits, frequency response."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from autopilot.control.pid import PID, PIDGains, PIDState

DT = 0.002  # 500 Hz
FS_RAD = 2.0 * math.pi / DT  # sample rate, rad/s


def _run(pid: PID, n: int, error, dt: float = DT, **kw_fns) -> np.ndarray:
    """Call pid.step n times at t_k = k*dt; error/kwargs are callables of t."""
    out = np.empty(n)
    for k in range(n):
        t = k * dt
        kwargs = {name: f(t) for name, f in kw_fns.items()}
        out[k] = pid.step(error(t), dt, **kwargs)
    return out


# ---------------------------------------------------------------- gains / transfer functions


def test_gains_validation():
    with pytest.raises(ValueError):
        PIDGains(1.0, 0.0, 0.0, -0.1)
    with pytest.raises(ValueError):
        PIDGains(1.0, 0.0, 0.0, 0.0, out_min=1.0, out_max=-1.0)
    with pytest.raises(ValueError):
        PIDGains(1.0, 0.0, 0.0, 0.0, i_min=1.0, i_max=0.0)
    with pytest.raises(ValueError):
        PIDGains(1.0, 0.0, 0.0, 0.0, kaw=-1.0)
    with pytest.raises(ValueError):
        PIDGains(float("nan"), 0.0, 0.0, 0.0)
    g = PIDGains(1.0, 2.0, 0.1, 0.01)
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.kp = 2.0  # type: ignore[misc]


def test_transfer_function_matches_formula():
    g = PIDGains(kp=1.5, ki=3.0, kd=0.08, tau_d=0.01)
    C = g.transfer_function()
    for w in (0.1, 1.0, 30.0, 500.0):
        s = 1j * w
        assert C(s) == pytest.approx(1.5 + 3.0 / s + 0.08 * s / (0.01 * s + 1.0), rel=1e-12)
    # zero gains give lower-order forms, no cancelled pole/zero pairs
    assert len(PIDGains(2.0, 0.0, 0.0, 0.0).transfer_function().poles()) == 0
    assert len(PIDGains(2.0, 1.0, 0.0, 0.0).transfer_function().poles()) == 1
    assert len(PIDGains(2.0, 0.0, 0.1, 0.01).transfer_function().poles()) == 1
    # derivative on measurement: r -> u is kp + ki/s; 2-DOF form is [C_r, -C]
    Cr = g.setpoint_transfer_function()
    assert Cr(1j) == pytest.approx(1.5 + 3.0 / 1j, rel=1e-12)
    two = g.two_dof_transfer_function()
    assert two.ninputs == 2 and two.noutputs == 1
    resp = two(2j)
    assert resp[0, 0] == pytest.approx(Cr(2j), rel=1e-12)
    assert resp[0, 1] == pytest.approx(-C(2j), rel=1e-12)
    g_err = g.with_(derivative_on_measurement=False)
    assert g_err.setpoint_transfer_function()(2j) == pytest.approx(C(2j), rel=1e-12)


# ---------------------------------------------------------------- closed-form step responses


def test_p_only_is_static_gain():
    pid = PID(PIDGains(kp=2.5, ki=0.0, kd=0.0, tau_d=0.0))
    for e in (0.0, 1.0, -3.2, 1e-3):
        assert pid.step(e, DT) == 2.5 * e
        assert not pid.saturated


def test_integral_of_constant_is_exact_ramp():
    ki, e = 4.0, 0.7
    pid = PID(PIDGains(kp=0.0, ki=ki, kd=0.0, tau_d=0.0))
    u = _run(pid, 500, lambda t: e)
    t = np.arange(500) * DT  # integration starts at the first call (t = 0)
    np.testing.assert_allclose(u, ki * e * t, rtol=1e-12, atol=1e-12)


def test_trapezoidal_integral_exact_for_ramp_with_jittered_dt():
    ki, c = 3.0, 2.0
    pid = PID(PIDGains(kp=0.0, ki=ki, kd=0.0, tau_d=0.0))
    rng = np.random.default_rng(1)
    t = 0.0
    assert pid.step(0.0, DT) == 0.0
    for _ in range(400):
        dt = DT * (1.0 + 0.5 * (rng.random() - 0.5))
        t += dt
        u = pid.step(c * t, dt)
        assert u == pytest.approx(ki * c * t * t / 2.0, rel=1e-10, abs=1e-14)


def _d_step_response(dt: float, kd: float, tau: float, n_tau: float = 6.0):
    """D-on-error block; error steps 0 -> 1 at the second call (t_1 = dt)."""
    pid = PID(PIDGains(kp=0.0, ki=0.0, kd=kd, tau_d=tau, derivative_on_measurement=False))
    n = int(round(n_tau * tau / dt)) + 1
    u = _run(pid, n, lambda t: 0.0 if t < 0.5 * dt else 1.0, dt=dt)
    return u, np.arange(n) * dt


def test_filtered_derivative_step_matches_backward_euler_closed_form():
    kd, tau = 0.05, 0.01
    u, _ = _d_step_response(DT, kd, tau)
    a = tau / (tau + DT)
    k = np.arange(1, len(u))
    assert u[0] == 0.0  # no derivative kick on the first sample
    np.testing.assert_allclose(u[1:], kd / (tau + DT) * a ** (k - 1), rtol=1e-12)
    # the filter preserves the impulse area: sum(D)*dt -> kd (exactly, as n -> inf)
    assert np.sum(u) * DT == pytest.approx(kd * (1.0 - a ** (len(u) - 1)), rel=1e-12)


def test_filtered_derivative_step_matches_analytic_first_order_to_first_order_in_dt():
    """Continuous kd*s/(tau*s+1) step response is (kd/tau)*exp(-t/tau); error is O(dt/tau)."""
    kd, tau = 0.05, 0.01
    errs = []
    for dt in (DT, DT / 2.0, DT / 4.0):
        u, t = _d_step_response(dt, kd, tau)
        analytic = kd / tau * np.exp(-(t[1:] - dt) / tau)  # step seen first at t_1 = dt
        err = np.max(np.abs(u[1:] - analytic)) / (kd / tau)
        assert err <= dt / tau  # first-order discretisation error bound
        errs.append(err)
    assert errs[0] / errs[1] == pytest.approx(2.0, rel=0.15)  # first-order convergence
    assert errs[1] / errs[2] == pytest.approx(2.0, rel=0.15)


def test_measured_rate_path_is_first_order_lowpass():
    """With a gyro rate, D = -kd/(tau s + 1) * ydot: rate step -> -kd*(1 - exp(-t/tau))."""
    kd, tau, rate = 0.02, 0.008, 1.5
    pid = PID(PIDGains(kp=0.0, ki=0.0, kd=kd, tau_d=tau))
    n = int(6 * tau / DT)
    u = _run(pid, n, lambda t: 0.0, measurement_rate=lambda t: rate)
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(u, -kd * rate * (1.0 - (tau / (tau + DT)) ** k), rtol=1e-12)
    analytic = -kd * rate * (1.0 - np.exp(-k * DT / tau))
    assert np.max(np.abs(u - analytic)) <= kd * rate * DT / tau


def test_differencing_and_measured_rate_agree_on_a_ramp():
    g = PIDGains(kp=0.3, ki=0.0, kd=0.04, tau_d=0.006)
    c = 2.0  # y = c*t
    a, b = PID(g), PID(g)
    ua = _run(a, 200, lambda t: -c * t, measurement=lambda t: c * t)
    ub = _run(b, 200, lambda t: -c * t, measurement_rate=lambda t: c)
    # differencing sees dx = 0 on the first sample only; afterwards both filters see the same
    # increments, and the difference decays with the filter pole
    assert ua[0] != ub[0]
    np.testing.assert_allclose(ua[-1], ub[-1], rtol=1e-9)


def test_derivative_input_validation():
    pid = PID(PIDGains(kp=1.0, ki=0.0, kd=0.1, tau_d=0.01))
    with pytest.raises(ValueError):
        pid.step(1.0, DT)  # D on measurement but neither y nor ydot given
    with pytest.raises(ValueError):
        pid.step(1.0, 0.0, measurement=0.0)
    with pytest.raises(ValueError):
        pid.step(float("nan"), DT, measurement=0.0)
    with pytest.raises(ValueError):
        pid.step(1.0, DT, error_rate=0.0, measurement=0.0)
    pe = PID(PIDGains(kp=1.0, ki=0.0, kd=0.1, tau_d=0.01, derivative_on_measurement=False))
    with pytest.raises(ValueError):
        pe.step(1.0, DT, measurement_rate=0.0)
    assert pe.step(1.0, DT) == 1.0  # differencing: no kick on the first sample
    # kd = 0: no derivative input needed
    assert PID(PIDGains(kp=1.0, ki=0.0, kd=0.0, tau_d=0.0)).step(2.0, DT) == 2.0


# ---------------------------------------------------------------- saturation / anti-windup


def _first_order_plant_step(g: PIDGains, t_end: float = 10.0, r: float = 1.0):
    """PI on y' = -y + u (tau = 1 s, unit gain), exact ZOH plant; returns y, u, saturated."""
    pid = PID(g)
    a = math.exp(-DT / 1.0)
    y = 0.0
    n = int(round(t_end / DT))
    ys, us, sat = np.empty(n), np.empty(n), np.empty(n, bool)
    for k in range(n):
        u = pid.step(r - y, DT, measurement=y)
        ys[k], us[k], sat[k] = y, u, pid.saturated
        y = a * y + (1.0 - a) * u
    return ys, us, sat


# kp = ki = 2 on 1/(s+1): the PI zero cancels the plant pole, so the linear closed loop is
# 2/(s+2): no overshoot at all. With |u| <= 1.2 (steady state needs u = 1) any overshoot
# is integrator windup.
_BASE = PIDGains(kp=2.0, ki=2.0, kd=0.0, tau_d=0.0, out_min=-1.2, out_max=1.2)


def test_linear_reference_has_no_overshoot():
    ys, _, sat = _first_order_plant_step(_BASE.with_(out_min=-1e9, out_max=1e9))
    assert not sat.any()
    assert ys.max() <= 1.0 + 1e-6
    t = np.arange(len(ys)) * DT
    np.testing.assert_allclose(ys, 1.0 - np.exp(-2.0 * t), atol=2e-3)


@pytest.mark.parametrize(
    "aw",
    [
        {"kaw": 2.0},
        {"kaw": 1e6},  # deadbeat tracking: stable thanks to the 1 - exp(-kaw dt) factor
        {"conditional_integration": True},
    ],
)
def test_anti_windup_reduces_overshoot_under_saturation(aw):
    y_none, u_none, sat_none = _first_order_plant_step(_BASE)
    y_aw, u_aw, sat_aw = _first_order_plant_step(_BASE.with_(**aw))
    assert sat_none[:10].all()  # the actuator starts saturated ...
    assert np.all(u_aw[:10] > 1.2 - 0.02)  # ... in both cases (deadbeat AW sits on the limit)
    over_none = y_none.max() - 1.0
    over_aw = y_aw.max() - 1.0
    assert over_none > 0.05  # windup overshoot
    assert over_aw < 0.005 and over_aw < 0.1 * over_none
    for y in (y_none, y_aw):  # both still converge (integral action)
        assert abs(y[-1] - 1.0) < 1e-3
    assert np.all(np.abs(u_aw) <= 1.2) and np.all(np.abs(u_none) <= 1.2)


def test_integrator_limits_clamp_and_help():
    g = _BASE.with_(i_min=-1.2, i_max=1.2)
    pid = PID(g)
    for _ in range(5000):
        pid.step(1.0, DT, measurement=0.0)
        assert -1.2 <= pid.i_term <= 1.2
    assert pid.i_term == 1.2
    y_lim, _, _ = _first_order_plant_step(g)
    y_none, _, _ = _first_order_plant_step(_BASE)
    assert y_lim.max() < y_none.max()


def test_anti_windup_inactive_when_not_saturated():
    wide = _BASE.with_(out_min=-1e9, out_max=1e9)
    y0, u0, _ = _first_order_plant_step(wide)
    y1, u1, _ = _first_order_plant_step(wide.with_(kaw=5.0, conditional_integration=True))
    assert np.array_equal(u0, u1) and np.array_equal(y0, y1)


def test_output_limits_respected_and_saturation_reported():
    g = PIDGains(
        kp=3.0, ki=20.0, kd=0.05, tau_d=0.004, out_min=-0.5, out_max=0.8, i_min=-0.3, i_max=0.3, kaw=10.0
    )
    pid = PID(g)
    rng = np.random.default_rng(7)
    n_sat = 0
    for _ in range(3000):
        e = rng.normal(scale=0.5)
        u = pid.step(e, DT * (0.5 + rng.random()), measurement=rng.normal(), feedforward=0.1)
        assert g.out_min <= u <= g.out_max
        assert u == min(max(pid.unsaturated_output, g.out_min), g.out_max)
        assert pid.saturated == (not g.out_min <= pid.unsaturated_output <= g.out_max)
        assert pid.output == u
        assert pid.unsaturated_output == pytest.approx(pid.p_term + pid.i_term + pid.d_term + 0.1)
        n_sat += pid.saturated
    assert 0 < n_sat < 3000


# ---------------------------------------------------------------- frequency response


def _measured_response(pid: PID, w: float, *, rate_mode: bool = False) -> complex:
    """Drive the block with a sampled sinusoid and fit the steady-state complex gain."""
    period = 2.0 * math.pi / w
    n_settle = int(0.1 / DT)
    n_fit = int(round(2.0 * period / DT)) if period < 1.0 else int(round(period / DT))
    n = n_settle + n_fit
    t = np.arange(n) * DT
    u = np.empty(n)
    for k in range(n):
        if rate_mode:  # D on measurement with an ideal gyro, r = 0: e = -y
            y, ydot = math.sin(w * t[k]), w * math.cos(w * t[k])
            u[k] = -pid.step(-y, DT, measurement_rate=ydot)  # report -u/y = C
        else:
            u[k] = pid.step(math.sin(w * t[k]), DT)
    tt = t[n_settle:]
    A = np.column_stack([np.sin(w * tt), np.cos(w * tt), np.ones_like(tt)])
    coef, *_ = np.linalg.lstsq(A, u[n_settle:], rcond=None)
    return complex(coef[0], coef[1])


# typical 500 Hz loop: derivative filter corner 1/tau_d = 400 rad/s (~fs/8)
GAINS_FR = PIDGains(kp=2.0, ki=4.0, kd=0.05, tau_d=0.0025, derivative_on_measurement=False)
W_TEST = (1.0, 10.0, 31.4, 62.8, FS_RAD / 20.0)  # up to 1/20 of the 500 Hz sample rate


def test_block_equals_its_discrete_transfer_function():
    Cd = GAINS_FR.discrete_transfer_function(DT)
    for w in W_TEST:
        g = _measured_response(PID(GAINS_FR), w)
        assert g == pytest.approx(complex(Cd(np.exp(1j * w * DT))), rel=1e-6)


def test_discrete_matches_continuous_at_low_frequency():
    """Below fs/20 the magnitude agrees within 3 %; the phase deviates by at most the
    half-sample lag (w*dt/2) of the backward-difference derivative, and so does the complex
    relative error (Tustin integrator: no phase error; P: exact)."""
    C = GAINS_FR.transfer_function()
    for w in W_TEST:
        g = _measured_response(PID(GAINS_FR), w)
        ratio = g / complex(C(1j * w))
        assert abs(ratio) == pytest.approx(1.0, abs=0.03)
        assert -(w * DT / 2.0) - 1e-4 <= np.angle(ratio) <= 1e-4
        assert abs(ratio - 1.0) <= w * DT / 2.0
        if w <= 10.0:
            assert abs(ratio - 1.0) < 0.005


def test_gyro_rate_path_matches_continuous_closely():
    """With a measured rate there is no differencing lag: within 5 % up to fs/20, 1 % to fs/50."""
    g_meas = GAINS_FR.with_(derivative_on_measurement=True)
    C = g_meas.transfer_function()
    for w in W_TEST:
        err = abs(_measured_response(PID(g_meas), w, rate_mode=True) / complex(C(1j * w)) - 1.0)
        assert err < (0.01 if w <= FS_RAD / 50.0 else 0.05)


# ---------------------------------------------------------------- determinism / checkpointing


def _scenario(pid: PID, n: int = 1500, seed: int = 3) -> list[float]:
    rng = np.random.default_rng(seed)
    return [pid.step(rng.normal(), DT, measurement=rng.normal()) for _ in range(n)]


def test_determinism_and_checkpoint_restore():
    g = PIDGains(kp=1.0, ki=5.0, kd=0.02, tau_d=0.005, out_min=-1.0, out_max=1.0, kaw=8.0)
    assert _scenario(PID(g)) == _scenario(PID(g))  # bit-identical

    pid = PID(g)
    _scenario(pid, 700, seed=11)
    snap = pid.state
    clone = copy.deepcopy(pid)
    from_state = PID(g, state=snap)
    tail = _scenario(pid, 500, seed=12)
    assert _scenario(clone, 500, seed=12) == tail
    assert _scenario(from_state, 500, seed=12) == tail
    pid.restore(snap)
    assert _scenario(pid, 500, seed=12) == tail
    # the snapshot is a copy, not a view: stepping did not change it
    assert snap != pid.state and snap == PID(g, state=snap).state

    pid.reset()
    assert pid.state == PIDState()
    pid.reset(integrator=0.4)
    assert pid.i_term == 0.4
    pid.gains = g.with_(i_max=0.25)  # new limits clamp the integrator, bumpless otherwise
    assert pid.i_term == 0.25


# ---------------------------------------------------------------- limits imposed downstream


def test_hold_integrator_restores_and_clamps():
    g = PIDGains(kp=1.0, ki=10.0, kd=0.0, tau_d=0.0, i_min=-0.5, i_max=0.5)
    pid = PID(g)
    pid.step(1.0, DT)
    pid.step(1.0, DT)
    before = pid.i_term
    assert before == pytest.approx(10.0 * DT)
    pid.step(1.0, DT)
    assert pid.i_term > before
    pid.hold_integrator(before)       # the allocation saturated: undo this step's integration
    assert pid.i_term == before
    pid.hold_integrator(3.0)
    assert pid.i_term == 0.5          # clamped to the integrator limits
    pid.hold_integrator(-3.0)
    assert pid.i_term == -0.5


def test_limit_output_drives_back_calculation():
    """A downstream limit that delivered only part of the output bleeds the integrator by
    (1 - exp(-kaw dt)) * (achieved - unsaturated) at the next step; without it nothing changes."""
    g = PIDGains(kp=0.0, ki=1.0, kd=0.0, tau_d=0.0, kaw=50.0)
    a, b = PID(g), PID(g)
    for pid in (a, b):
        pid.step(0.0, DT)
        pid.reset(integrator=1.0)
        pid.step(0.0, DT)                 # output 1.0, unsaturated by the block itself
    a.limit_output(0.4)                   # e.g. the tilt limit delivered 0.4 of it
    a.step(0.0, DT)
    b.step(0.0, DT)
    assert b.i_term == 1.0
    assert a.i_term == pytest.approx(1.0 + (-math.expm1(-50.0 * DT)) * (0.4 - 1.0), rel=1e-12)
