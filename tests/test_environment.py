"""Physics checks of the Mars atmosphere and wind models (SI units, NED frame)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import welch

from sitl.environment import (
    Atmosphere,
    DiscreteGust,
    DrydenTurbulence,
    SteadyWind,
    WindField,
    low_altitude_ratios,
    sutherland_viscosity,
)
from sitl.params import EnvironmentParams

ENV = EnvironmentParams()


# ----------------------------------------------------------------------------- atmosphere
def test_density_at_surface_and_scale_height():
    atm = Atmosphere(ENV)
    assert atm.density(0.0) == pytest.approx(ENV.air_density, rel=1e-12)
    h = ENV.density_scale_height
    assert atm.density(h) == pytest.approx(ENV.air_density / math.e, rel=1e-12)
    for alt in (1.0, 10.0, 100.0, 3000.0):
        assert atm.density(alt) == pytest.approx(ENV.air_density * math.exp(-alt / h), rel=1e-12)
    alts = [0.0, 1.0, 5.0, 50.0, 500.0]
    dens = [atm.density(a) for a in alts]
    assert all(a > b for a, b in zip(dens[:-1], dens[1:], strict=True))
    # GRC model: p ~ exp(-9e-5 h), i.e. 0.09 % per 10 m near the surface
    assert atm.density(10.0) / atm.density(0.0) == pytest.approx(math.exp(-9e-4), rel=1e-5)


def test_temperature_lapse_and_ideal_gas_pressure():
    atm = Atmosphere(ENV)
    assert atm.temperature(0.0) == ENV.temperature
    assert atm.temperature(1000.0) == pytest.approx(ENV.temperature - 0.998, abs=1e-12)
    for alt in (0.0, 3.0, 1000.0):
        assert atm.pressure(alt) == pytest.approx(
            atm.density(alt) * ENV.gas_constant * atm.temperature(alt), rel=1e-12
        )
    # Jezero surface pressure is of order 700-750 Pa (first flight: 748 Pa at 0.0168 kg/m^3)
    assert 650.0 < atm.pressure(0.0) < 800.0
    assert isinstance(atm.density(3.0), float) and isinstance(atm.pressure(3.0), float)


@pytest.mark.parametrize("temp, sound", [(210.0, 226.0), (230.0, 237.0), (250.0, 247.0)])
def test_speed_of_sound(temp, sound):
    atm = Atmosphere(dataclasses.replace(ENV, temperature=temp))
    assert atm.speed_of_sound(0.0) == pytest.approx(sound, abs=1.0)
    assert atm.speed_of_sound(0.0) == pytest.approx(
        dataclasses.replace(ENV, temperature=temp).speed_of_sound, rel=1e-12
    )


@pytest.mark.parametrize("temp, mu", [(210.0, 1.06e-5), (230.0, 1.16e-5), (250.0, 1.26e-5)])
def test_viscosity_matches_reference(temp, mu):
    assert sutherland_viscosity(temp) == pytest.approx(mu, rel=0.02)
    atm = Atmosphere(dataclasses.replace(ENV, temperature=temp))
    assert atm.viscosity(0.0) == pytest.approx(mu, rel=0.02)
    # colder aloft -> lower viscosity; kinematic viscosity grows with height (density falls faster)
    assert atm.viscosity(1000.0) < atm.viscosity(0.0)
    assert atm.kinematic_viscosity(1000.0) > atm.kinematic_viscosity(0.0)


# ----------------------------------------------------------------------------- steady wind + gust
def test_steady_wind_is_cheap_copy():
    env = dataclasses.replace(ENV, wind_north=3.0, wind_east=-4.0, wind_down=0.5)
    wf = WindField.from_params(env, seed=1)
    assert wf.turbulence is None and wf.gust is None
    v = wf.velocity(10.0, (1.0, 2.0, -3.0))
    np.testing.assert_array_equal(v, [3.0, -4.0, 0.5])
    v[:] = 0.0  # the caller owns the returned array
    np.testing.assert_array_equal(wf.velocity(11.0, (5.0, 0.0, 0.0)), [3.0, -4.0, 0.5])
    np.testing.assert_array_equal(wf.velocity_batch([0.0, 1.0], np.zeros(3)), [[3.0, -4.0, 0.5]] * 2)
    np.testing.assert_array_equal(SteadyWind(1.0, 2.0, 3.0).velocity(0.0), [1.0, 2.0, 3.0])


def test_thesis_gust_sharp_edges():
    """10 m/s horizontal for 3 s at t = 42 s (thesis section 4)."""
    env = dataclasses.replace(ENV, gust_speed=10.0, gust_direction=math.pi / 2)  # blowing toward east
    wf = WindField.from_params(env, seed=0)
    pos = (0.0, 0.0, -3.0)
    for t in (0.0, 41.0, 41.999999):
        np.testing.assert_array_equal(wf.velocity(t, pos), 0.0)
    for t in (42.0, 43.5, 44.999):
        np.testing.assert_allclose(wf.velocity(t, pos), [0.0, 10.0, 0.0], atol=1e-12)
    for t in (45.0, 45.001, 100.0):
        np.testing.assert_array_equal(wf.velocity(t, pos), 0.0)


@pytest.mark.parametrize("direction", [0.0, math.pi / 2, 3 * math.pi / 4, -math.pi / 3])
def test_gust_direction_is_toward(direction):
    g = DiscreteGust(10.0, direction, 42.0, 3.0)
    v = g.velocity(43.5)
    assert math.hypot(v[0], v[1]) == pytest.approx(10.0)
    assert v[2] == 0.0
    assert math.atan2(v[1], v[0]) == pytest.approx(math.atan2(math.sin(direction), math.cos(direction)))


def test_gust_one_minus_cosine_edges():
    tr = 0.5
    g = DiscreteGust(10.0, 0.0, 42.0, 3.0, rise_time=tr)
    assert g.shape(41.9) == 0.0 and g.shape(42.0) == 0.0
    assert g.shape(42.0 + tr / 2) == pytest.approx(0.5)  # half amplitude half way up
    assert g.shape(42.0 + 0.9 * tr) < 1.0
    assert g.shape(42.0 + tr) == pytest.approx(1.0)  # full amplitude after exactly rise_time
    assert g.shape(43.5) == 1.0
    assert g.shape(45.0 - tr) == pytest.approx(1.0)
    assert g.shape(45.0 - tr / 2) == pytest.approx(0.5)
    assert g.shape(45.0) == 0.0 and g.shape(46.0) == 0.0
    # continuous, with bounded slope (max slope of the 1-cosine = pi/(2 tr) per s) and zero slope at
    # the ends of each ramp
    dt = 1e-4
    t = np.arange(41.5, 45.5, dt)
    f = g.shape_batch(t)
    np.testing.assert_allclose(f, [g.shape(x) for x in t], atol=1e-12)
    assert np.abs(np.diff(f)).max() <= math.pi / (2 * tr) * dt * 1.001
    assert g.shape(42.0 + 1e-3) < 1e-4 and 1.0 - g.shape(42.0 + tr - 1e-3) < 1e-4
    # a rise time longer than half the duration gives a single 1-cosine pulse
    pulse = DiscreteGust(10.0, 0.0, 0.0, 2.0, rise_time=5.0)
    assert pulse.shape(1.0) == pytest.approx(1.0) and pulse.shape(0.5) == pytest.approx(0.5)


# ----------------------------------------------------------------------------- turbulence
SIG_H, SIG_V, L_H, L_V, V_CONV = 1.5, 0.75, 30.0, 4.0, 10.0
FS, T_REC = 10.0, 3000.0


@pytest.fixture(scope="module")
def record():
    """A long record at a fixed point: (turbulence model, times s, NED velocities m/s)."""
    tb = DrydenTurbulence(SIG_H, SIG_V, L_H, L_V, seed=7, mean_speed=V_CONV, direction=0.0)
    t = np.arange(0.0, T_REC, 1.0 / FS)
    return tb, t, tb.velocity_batch(t, np.array([0.0, 0.0, -3.0]))


def test_same_seed_same_field_different_seed_different():
    args = (SIG_H, SIG_V, L_H, L_V)
    a = DrydenTurbulence(*args, seed=3, mean_speed=4.0, direction=0.3)
    b = DrydenTurbulence(*args, seed=3, mean_speed=4.0, direction=0.3)
    c = DrydenTurbulence(*args, seed=4, mean_speed=4.0, direction=0.3)
    t = np.linspace(0.0, 60.0, 301)
    pos = np.column_stack([np.linspace(0, 20, t.size), np.zeros(t.size), np.full(t.size, -3.0)])
    va, vb, vc = (m.velocity_batch(t, pos) for m in (a, b, c))
    np.testing.assert_array_equal(va, vb)
    assert np.abs(va - vc).max() > 0.3 * SIG_V
    for ti, pi in zip(t[:20], pos[:20], strict=True):
        np.testing.assert_array_equal(a.velocity(ti, pi), b.velocity(ti, pi))
    env = dataclasses.replace(ENV, turbulence_intensity=1.0)
    w1, w2 = WindField.from_params(env, seed=11), WindField.from_params(env, seed=11)
    np.testing.assert_array_equal(w1.velocity(5.0, (1.0, 2.0, -3.0)), w2.velocity(5.0, (1.0, 2.0, -3.0)))


def test_pure_function_of_time_and_position():
    tb = DrydenTurbulence(SIG_H, SIG_V, L_H, L_V, seed=5, mean_speed=3.0, direction=1.0)
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0.0, 100.0, 200))
    pos = rng.normal(0.0, 10.0, (200, 3))
    in_order = np.array([tb.velocity(ti, pi) for ti, pi in zip(t, pos, strict=True)])
    perm = rng.permutation(t.size)
    shuffled = np.empty_like(in_order)
    for i in perm:
        shuffled[i] = tb.velocity(t[i], pos[i])
    np.testing.assert_array_equal(in_order, shuffled)
    # again, after unrelated evaluations elsewhere
    tb.velocity_batch(rng.uniform(0, 1e3, 500), rng.normal(0, 100, (500, 3)))
    np.testing.assert_array_equal(in_order, np.array([tb.velocity(ti, pi) for ti, pi in zip(t, pos, strict=True)]))
    # batch == scalar to rounding; list/tuple positions accepted
    np.testing.assert_allclose(tb.velocity_batch(t, pos), in_order, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tb.velocity(t[0], list(pos[0])), in_order[0], rtol=0, atol=0)


def test_variance_per_axis(record):
    _, _, v = record
    sig2 = np.array([SIG_H**2, SIG_H**2, SIG_V**2])
    np.testing.assert_allclose(v.var(axis=0), sig2, rtol=0.10)


def test_zero_mean(record):
    _, _, v = record
    # a Dryden process averaged over T has std ~ sigma*sqrt(2 L / (V T)) ~ 0.045 sigma here
    sig = np.array([SIG_H, SIG_H, SIG_V])
    assert np.all(np.abs(v.mean(axis=0)) < 0.15 * sig)


def test_welch_psd_matches_dryden(record):
    tb, _, v = record
    f, p = welch(v, fs=FS, nperseg=4096, axis=0)
    df = f[1] - f[0]
    fc = V_CONV / (2 * math.pi * L_H)  # longitudinal corner, 0.053 Hz
    # mid band fc/2 .. 15 fc: the Welch estimate divided by the analytic PSD averages to 1 (a sum of
    # sinusoids has a line spectrum, so single Welch bins scatter; band averages are the meaningful test)
    mid = (f > 0.5 * fc) & (f < 0.8)
    np.testing.assert_allclose((p[mid] / tb.psd_ned(f[mid]).T).mean(axis=0), 1.0, atol=0.15)
    # octave bands from fc/2 to 16 fc: measured power within 25 % of the analytic band variance
    edges = 0.025 * 2.0 ** np.arange(6)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        m = (f >= lo) & (f < hi)
        np.testing.assert_allclose(p[m].sum(axis=0) * df, tb.band_variance_ned(lo, hi), rtol=0.25)
    # high band (10 fc .. 75 fc): lateral power exceeds longitudinal by the Dryden shape ratio, -> 3/2
    lo, hi = 0.5, 4.0
    band = (f >= lo) & (f < hi)
    analytic = tb.band_variance_ned(lo, hi)
    assert analytic[1] / analytic[0] == pytest.approx(1.5, rel=0.02)
    assert p[band, 1].sum() / p[band, 0].sum() == pytest.approx(analytic[1] / analytic[0], rel=0.2)


def test_taylor_frozen_field_advected_with_mean_wind():
    speed, direction = 5.0, math.radians(30.0)
    tb = DrydenTurbulence(SIG_H, SIG_V, L_H, L_V, seed=2, mean_speed=speed, direction=direction)
    c = speed * np.array([math.cos(direction), math.sin(direction), 0.0])
    x0 = np.array([3.0, -7.0, -2.0])
    for t, dt in ((0.0, 1.0), (10.0, 7.5), (50.0, 30.0)):
        np.testing.assert_allclose(tb.velocity(t + dt, x0 + c * dt), tb.velocity(t, x0), atol=1e-9)


def test_spatial_structure():
    tb = DrydenTurbulence(SIG_H, SIG_V, L_H, L_V, seed=9, mean_speed=V_CONV)
    t = np.arange(0.0, 1200.0, 0.25)
    base = tb.velocity_batch(t, np.zeros(3))
    near = tb.velocity_batch(t, np.array([0.0, 0.1, 0.0]))
    far = tb.velocity_batch(t, np.array([0.0, 10 * L_H, 0.0]))  # 300 m across the wind
    for axis in (0, 1):
        assert np.corrcoef(base[:, axis], near[:, axis])[0, 1] > 0.95
        assert abs(np.corrcoef(base[:, axis], far[:, axis])[0, 1]) < 0.35


def test_hover_in_still_air_sees_turbulence_and_vertical_is_weaker():
    env = dataclasses.replace(ENV, turbulence_intensity=1.0)
    wf = WindField.from_params(env, seed=1)
    tb = wf.turbulence
    assert tb.mean_speed == WindField.MIN_CONVECTION_SPEED  # still air: swept at the floor speed
    sig_ratio, len_ratio = low_altitude_ratios(3.0)
    assert sig_ratio == pytest.approx(0.509, abs=0.002) and len_ratio == pytest.approx(0.133, abs=0.002)
    assert tb.sigma_v == pytest.approx(sig_ratio * 1.0) and tb.length_v == pytest.approx(len_ratio * 30.0)
    t = np.arange(0.0, 600.0, 0.2)
    v = wf.velocity_batch(t, np.array([0.0, 0.0, -3.0]))
    std = v.std(axis=0)
    assert std[0] > 0.4 and std[1] > 0.4 and std[2] > 0.3
    # continuous at the 1 kHz physics step: increments over 1 ms are far below the Dryden bound
    # std(v(t + dt) - v(t)) ~ sigma sqrt(3 V dt / L) (lateral form, dt << L/V)
    fine = wf.velocity_batch(np.arange(0.0, 5.0, 1e-3), np.array([0.0, 0.0, -3.0]))
    bound = np.array([1.0, 1.0, tb.sigma_v]) * np.sqrt(3 * tb.mean_speed * 1e-3 / np.array([30.0, 30.0, tb.length_v]))
    assert np.all(np.diff(fine, axis=0).std(axis=0) < bound)
    # with a steady wind the field is convected with it (Taylor) at the wind speed and direction
    windy = WindField.from_params(dataclasses.replace(env, wind_north=0.0, wind_east=6.0), seed=1)
    assert windy.turbulence.mean_speed == 6.0
    assert windy.turbulence.direction == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(windy.velocity_batch(t, np.zeros(3)).mean(axis=0), [0.0, 6.0, 0.0], atol=0.25)


def test_wind_field_composes_components():
    """The total is the steady wind, plus the gust profile the parameters describe, plus the Dryden field
    the parameters describe (checked against quantities built here from the parameters, not against the
    field's own parts)."""
    env = dataclasses.replace(ENV, wind_north=2.0, wind_east=-1.0, gust_speed=10.0, gust_direction=math.pi / 2,
                              gust_start=42.0, gust_duration=3.0, gust_rise_time=0.5, turbulence_intensity=0.8)
    pos = np.array([1.0, -2.0, -3.0])
    calm = WindField.from_params(dataclasses.replace(env, turbulence_intensity=0.0), seed=4)
    # steady + gust: before, half way up the 1-cosine rise, on the plateau, half way down, after
    expected = {41.9: [2.0, -1.0, 0.0], 42.25: [2.0, 4.0, 0.0], 43.5: [2.0, 9.0, 0.0], 44.75: [2.0, 4.0, 0.0],
                45.0: [2.0, -1.0, 0.0]}
    for t, v in expected.items():
        np.testing.assert_allclose(calm.velocity(t, pos), v, atol=1e-12)
    np.testing.assert_allclose(calm.velocity_batch(list(expected), pos), list(expected.values()), atol=1e-12)
    # the turbulence: sigma_h = intensity, the MIL-HDBK low-altitude ratios at 3 m, convected along the
    # steady wind at its speed (above the 2 m/s floor), same seed
    sig_ratio, len_ratio = low_altitude_ratios(3.0)
    ref = DrydenTurbulence(0.8, 0.8 * sig_ratio, env.turbulence_length, env.turbulence_length * len_ratio,
                           seed=4, mean_speed=math.hypot(2.0, -1.0), direction=math.atan2(-1.0, 2.0))
    wf = WindField.from_params(env, seed=4)
    t = np.linspace(30.0, 50.0, 2001)
    total = wf.velocity_batch(t, pos)
    np.testing.assert_allclose(total - calm.velocity_batch(t, pos), ref.velocity_batch(t, pos), atol=1e-12)
    np.testing.assert_allclose(np.array([wf.velocity(ti, pos) for ti in t]), total, atol=1e-12)
    # and the turbulence is really there (not a zero field)
    assert np.std(total[:, 0]) > 0.1
