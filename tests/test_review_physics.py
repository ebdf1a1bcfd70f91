"""Issue 6, "physics bugs the suite lets through": fast tests of facts a mutation probe found untested.

* the rigid-body translational equations carry omega x V (body-axis velocities in a rotating frame);
* blowback tilts the tip-path planes away from the air-relative motion (speed stability), with the
  Mettler/Padfield magnitude the model documents;
* ``linearize.jacobians`` is a Richardson-extrapolated central difference: exact derivatives of a known
  function to O(h^4) (plain central differences: O(h^2)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl import model
from sitl.analysis.linearize import STEP_STATE, jacobians
from sitl.analysis.trim import steady_flapping
from sitl.plant import Plant, euler_to_quat, quat_to_dcm


def _free_state(v, rates, vel_body, attitude=(0.3, -0.2, 1.1), altitude=20.0):
    """Well above the ground, zero-lift collectives on both servos, flapping at zero."""
    x = np.zeros(model.NX)
    x[2] = -altitude
    x[3:7] = euler_to_quat(*attitude)
    x[7:10] = vel_body
    x[10:13] = rates
    x[17] = x[20] = v.zero_lift_angle
    return x


@pytest.mark.parametrize("rates", [(0.4, 0.0, 0.0), (0.0, -0.4, 0.0), (0.0, 0.0, 0.4), (0.4, -0.3, 0.25)])
def test_coasting_body_has_ned_acceleration_g(flight, rates):
    """Zero-lift collectives (no thrust), the wind equal to the vehicle's NED velocity (no air-relative
    velocity: no drag, no induced flow), rotating: the only force is gravity, so the NED acceleration
    d/dt (R v_B) = R (v_B' + omega x v_B) must be exactly g e3.  Dropping omega x V from the body-axis
    equations leaves R (omega x v_B) ~ 0.9 m/s^2 here (2 m/s, 0.4 rad/s)."""
    v, e = flight
    plant = Plant(v, e)
    vel_body = np.array([2.0, -1.0, 0.5])
    x = _free_state(v, rates, vel_body)
    R = quat_to_dcm(x[3:7])
    wind = R @ vel_body                        # the air moves with the vehicle
    u = np.array([v.zero_lift_angle, 0.0, 0.0, 0.0])
    xdot, aux = plant.derivatives(x, u, wind, e.air_density)
    assert aux[model.AUX_T_UP] == 0.0 and aux[model.AUX_T_LOW] == 0.0
    np.testing.assert_allclose(aux[model.AUX_SPECIFIC_FORCE:model.AUX_SPECIFIC_FORCE + 3], 0.0, atol=1e-15)
    omega = np.asarray(rates)
    a_ned = R @ (xdot[7:10] + np.cross(omega, vel_body))
    np.testing.assert_allclose(a_ned, [0.0, 0.0, e.gravity], rtol=0, atol=1e-12)
    # no roll or pitch moment acts either (no thrust, no flapping, no air-relative velocity): the angular
    # accelerations are Euler's torque-free terms, p' = (Iyy - Izz) q r / Ixx, q' = (Izz - Ixx) r p / Iyy
    p, q, r = rates
    assert xdot[10] == pytest.approx((v.inertia_yy - v.inertia_zz) * q * r / v.inertia_xx, rel=1e-12, abs=1e-15)
    assert xdot[11] == pytest.approx((v.inertia_zz - v.inertia_xx) * r * p / v.inertia_yy, rel=1e-12, abs=1e-15)
    # the body-axis derivative itself is not g e3 when rotating: what omega x V contributes is there
    assert np.linalg.norm(R @ xdot[7:10] - [0.0, 0.0, e.gravity]) > 0.3
    # and the NED velocity integrated over a short coast agrees (RK4, 1 ms steps, the air moving with it)
    plant2 = Plant(v, e, wind=_FollowingWind(plant, x))
    xs = x.copy()
    for k in range(20):
        xs = plant2.step(xs, u, k * 1e-3, 1e-3)
        plant2.wind.update(xs)
    dv = quat_to_dcm(xs[3:7]) @ xs[7:10] - R @ vel_body
    np.testing.assert_allclose(dv / 0.02, [0.0, 0.0, e.gravity], rtol=0, atol=2e-3)


class _FollowingWind:
    """The air velocity equal to the vehicle's current NED velocity (held over each RK4 step)."""

    def __init__(self, plant, x):
        self.update(x)

    def update(self, x):
        self.v = quat_to_dcm(x[3:7]) @ x[7:10]

    def velocity(self, t, pos):
        return self.v


@pytest.mark.parametrize("axis, sign", [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)])
def test_blowback_tilts_the_discs_away_from_the_air_relative_motion(flight, trimmed, axis, sign):
    """At hover collective, zero cyclic, level, moving through the air along body x (axis 0) or y (1):
    each disc tilts back against the motion (moving forward: a > 0, aft; moving right: b < 0, left), by
    K_cyc K_bb (8/3 theta_i - 2 lambda_i) mu_i per rotor.  That is what makes the hover speed-stable."""
    v, e = flight
    plant = Plant(v, e)
    speed = 1.5 * sign
    x = np.zeros(model.NX)
    x[2] = -20.0
    x[3] = 1.0
    x[7 + axis] = speed
    u = np.array([trimmed.u[0], 0.0, 0.0, trimmed.u[3]])
    servo = np.empty(6)
    model.mix(u, plant.consts, servo)
    x[17:23] = servo
    tilts = steady_flapping(plant, x, u, np.zeros(3), e.air_density)
    _, aux = plant.derivatives(x, u, np.zeros(3), e.air_density)
    vtip = v.rotor_speed * v.rotor_radius
    for i, (coll, lam) in enumerate(((servo[0], aux[model.AUX_LAM_UP]), (servo[3], aux[model.AUX_LAM_LOW]))):
        a, b = tilts[2 * i], tilts[2 * i + 1]
        bb = v.flap_cyclic_gain * v.flap_blowback * (8.0 / 3.0 * (coll - v.zero_lift_angle) - 2.0 * lam)
        assert bb > 0
        mu = speed / vtip
        if axis == 0:
            assert sign * a > 0 and a == pytest.approx(bb * mu, rel=1e-9) and b == pytest.approx(0.0, abs=1e-15)
        else:
            assert sign * b < 0 and b == pytest.approx(-bb * mu, rel=1e-9) and a == pytest.approx(0.0, abs=1e-15)
    # the tilted thrust opposes the motion (the disc normal leans against the velocity)
    x[13:17] = tilts
    xdot, _ = plant.derivatives(x, u, np.zeros(3), e.air_density)
    thrust_force = [-aux[model.AUX_T_UP] * math.sin(tilts[0]) - aux[model.AUX_T_LOW] * math.sin(tilts[2]),
                    aux[model.AUX_T_UP] * math.sin(tilts[1]) + aux[model.AUX_T_LOW] * math.sin(tilts[3])]
    assert sign * thrust_force[axis] < 0
    assert sign * xdot[7 + axis] < 0


class _Known:
    """f(x, u) = sin(W x + V u) + 0.5 (W x)^3 / (1 + x.x): Jacobian at 0 is (W, V); non-zero odd
    derivatives of every order, so both the h^2 and the h^4 error terms are present."""

    def __init__(self, n=9, seed=3):
        rng = np.random.default_rng(seed)
        self.n = n
        self.W = rng.normal(0.0, 1.0, (n, n))
        self.V = rng.normal(0.0, 1.0, (n, model.NU))

    def __call__(self, x, u):
        x, u = np.asarray(x, float), np.asarray(u, float)
        return np.sin(self.W @ x + self.V @ u) + 0.5 * (self.W @ x) ** 3 / (1.0 + x @ x)


def _err(f, scale, method):
    A, B = jacobians(f, scale=scale, method=method)
    return max(np.abs(A - f.W).max(), np.abs(B - f.V).max())


def test_jacobians_are_exact_to_fourth_order():
    f = _Known()
    # at the shipped steps the Jacobian of this O(1) function is good to ~1e-9 (the round-off floor)
    assert _err(f, 1.0, "richardson") < 1e-8
    # halving the steps divides the Richardson error by ~16 (O(h^4)) and the central one by ~4 (O(h^2));
    # the scales keep the steps (1e-5..1e-3 times scale) well above round-off and below 0.1
    s = 64.0
    r_rich = _err(f, s, "richardson") / _err(f, s / 2, "richardson")
    r_cent = _err(f, s, "central") / _err(f, s / 2, "central")
    assert 13.0 < r_rich < 19.0, r_rich
    assert 3.6 < r_cent < 4.4, r_cent
    assert _err(f, s, "richardson") < 0.05 * _err(f, s, "central")
    # one coordinate against the Taylor series: for an odd f = a1 x + a3 x^3 + a5 x^5 + ... the central
    # difference is D(h) = a1 + a3 h^2 + a5 h^4 + ..., and Richardson's (4 D(h/2) - D(h)) / 3 leaves
    # a1 - a5 h^4 / 4 + O(h^6).  Here f = sin(w x) + 0.5 w^3 x^3 / (1 + x^2): a5 = w^5 / 120 - w^3 / 2.
    g = _Known(n=1)
    w = 2.0
    g.W, g.V = np.array([[w]]), np.zeros((1, model.NU))
    scale = 100.0
    h = STEP_STATE[0] * scale
    A, B = jacobians(g, scale=scale)
    a5 = w**5 / 120.0 - w**3 / 2.0
    assert A[0, 0] - w == pytest.approx(-a5 * h**4 / 4.0, rel=0.03)
    assert np.all(B == 0.0)
