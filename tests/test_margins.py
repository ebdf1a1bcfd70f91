"""Tests for autopilot.control.design.margins against loops with known margins.

Known cases:
* L = k/(s(s+1)(s+2)): phase crossover at sqrt(2) rad/s, |L(j sqrt 2)| = k/6, so
  GM = 20 log10(6/k). With k = sqrt(10) the gain crossover is 1 rad/s and
  PM = 180 - 90 - 45 - atan(1/2) = atan(1/3) = 18.43 deg.
* L = K/(s(tau s + 1)): wc^2 = (sqrt(1 + 4 K^2 tau^2) - 1)/(2 tau^2), PM = 90 - atan(tau wc),
  GM infinite.
* L = k/s: S - T = (s - k)/(s + k) is all-pass, so the balanced disk margin is alpha = 2
  (disk = right half-plane): infinite disk gain margin, 90 deg disk phase margin.
* Spinning satellite (Skogestad & Postlethwaite, Multivariable Feedback Control, 2nd ed.,
  2005, Sec. 3.7.1; MathWorks "MIMO Stability Margins for Spinning Satellite"):
  P = C (sI - A)^-1 with A = [[0, a], [-a, 0]], B = I, C = [[1, a], [-a, 1]], a = 10,
  i.e. 1/(s^2 + a^2) [[s - a^2, a(s+1)], [-a(s+1), s - a^2]], K = I. Loop-at-a-time
  each loop is exactly 1/s (GM inf, PM 90 deg), yet S&P show the input-gain perturbation
  eps1 = -eps2 with |eps| = 1/sqrt(a^2 + 1) ~ 0.0995 destabilises it.
  Multiloop disk margin (derived here): T = (I + aJ)/(s + 1) with J = [[0,1],[-1,0]], so
  M = S - I/2 = I/2 - T is normal and mu = sigma_max = max |1/2 - (1 +- ja)/(1 + jw)|;
  maximising over w gives w* = sqrt(a^2 + 1) - a and alpha = 2 (sqrt(a^2 + 1) - a)
  = 0.099751 (DGM 0.867 dB, i.e. gains in [0.905, 1.105]; DPM 5.71 deg).
  At w = 0 the value is 1/sqrt(a^2 + 1/4) and is tight for real gains: diag(g, 1/g) with
  g = (2 + alpha0)/(2 - alpha0) puts a closed-loop pole exactly at s = 0.
"""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest

from autopilot.control.design import (
    bode_data,
    default_omega,
    disk_margin_to_gain_phase,
    json_safe,
    loop_margins,
    multiloop_disk_margins,
    nichols_plot,
)
from autopilot.control.pid import PIDGains

s = ct.tf("s")


def third_order(k: float) -> ct.TransferFunction:
    return k / (s * (s + 1) * (s + 2))


def integrator_lag(K: float, tau: float) -> ct.TransferFunction:
    return K / (s * (tau * s + 1))


def satellite(a: float = 10.0) -> ct.StateSpace:
    return ct.ss([[0.0, a], [-a, 0.0]], np.eye(2), [[1.0, a], [-a, 1.0]], np.zeros((2, 2)))


def _stable_loops():
    pid = PIDGains(kp=0.8, ki=0.4, kd=0.1, tau_d=0.02).transfer_function()
    return {
        "k3": third_order(math.sqrt(10.0)),
        "k3_low": third_order(1.0),
        "int_lag": integrator_lag(10.0, 0.1),
        "pctrl": ct.tf(25, [1, 10, 10, 10]),  # python-control's own SISO disk-margin test loop
        "pid_plant": pid * ct.tf([1.0], [0.5, 1.0, 0.0]),  # PID on 1/(s(0.5 s + 1))
    }


# ------------------------------------------------------------------ classical margins


@pytest.mark.parametrize("k", [1.0, math.sqrt(10.0), 3.0])
def test_third_order_loop_gain_margin_and_phase_crossover(k):
    m = loop_margins(third_order(k))
    assert m["phase_crossover_rad_s"] == pytest.approx(math.sqrt(2.0), rel=1e-9)
    assert m["gain_margin_db"] == pytest.approx(20.0 * math.log10(6.0 / k), abs=1e-9)
    assert m["closed_loop_stable"]


def test_third_order_loop_phase_margin_closed_form():
    m = loop_margins(third_order(math.sqrt(10.0)))
    assert m["crossover_rad_s"] == pytest.approx(1.0, rel=1e-9)
    assert m["phase_margin_deg"] == pytest.approx(math.degrees(math.atan(1.0 / 3.0)), abs=1e-9)


@pytest.mark.parametrize("K,tau", [(10.0, 0.1), (2.0, 0.5), (50.0, 0.02)])
def test_integrator_plus_lag_phase_margin_closed_form(K, tau):
    m = loop_margins(integrator_lag(K, tau))
    wc = math.sqrt((math.sqrt(1.0 + 4.0 * K * K * tau * tau) - 1.0) / (2.0 * tau * tau))
    assert m["crossover_rad_s"] == pytest.approx(wc, rel=1e-9)
    assert m["phase_margin_deg"] == pytest.approx(90.0 - math.degrees(math.atan(tau * wc)), abs=1e-9)
    assert m["gain_margin_db"] == math.inf
    assert math.isnan(m["phase_crossover_rad_s"])
    safe = json_safe(m)
    assert safe["gain_margin_db"] == "inf" and safe["phase_crossover_rad_s"] is None
    json.dumps(safe, allow_nan=False)


def test_unstable_loop_is_flagged_and_has_zero_disk_margin():
    m = loop_margins(third_order(10.0))  # k > 6
    assert not m["closed_loop_stable"]
    assert m["gain_margin_db"] == pytest.approx(20.0 * math.log10(0.6), abs=1e-9)  # negative
    assert m["disk_margin"] == 0.0
    assert m["disk_gain_margin_db"] == 0.0 and m["disk_phase_margin_deg"] == 0.0


def test_discrete_loop_margins_close_to_continuous():
    L = third_order(math.sqrt(10.0))
    mc = loop_margins(L)
    md = loop_margins(ct.c2d(L, 0.002, "zoh"))  # 500 Hz; must not warn nor mis-solve
    assert md["crossover_rad_s"] == pytest.approx(1.0, rel=1e-4)
    # ZOH costs about w*dt/2 of phase at crossover (0.06 deg here)
    assert mc["phase_margin_deg"] - md["phase_margin_deg"] == pytest.approx(math.degrees(0.001), abs=0.01)
    assert md["gain_margin_db"] == pytest.approx(mc["gain_margin_db"], abs=0.05)
    assert md["disk_margin"] == pytest.approx(mc["disk_margin"], rel=0.01)


# ------------------------------------------------------------------ disk margins, SISO


@pytest.mark.parametrize("k", [0.5, 1.0, 7.0])
def test_integrator_loop_has_balanced_disk_margin_two(k):
    m = loop_margins(k / s)
    assert m["disk_margin"] == 2.0
    assert m["disk_gain_margin_db"] == math.inf
    assert m["disk_phase_margin_deg"] == pytest.approx(90.0)
    assert m["phase_margin_deg"] == pytest.approx(90.0) and m["gain_margin_db"] == math.inf
    # min |1 + L| = 1 is approached only as w -> inf (python-control alone reports inf)
    assert m["stability_margin"] == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("name", list(_stable_loops()))
def test_disk_margin_relations_and_bounds(name):
    L = _stable_loops()[name]
    m = loop_margins(L)
    alpha = m["disk_margin"]
    assert 0.0 < alpha < 2.0
    # skew 0: DGM = 20 log10((2 + a)/(2 - a)), DPM = 2 atan(a/2)
    assert m["disk_gain_margin_db"] == pytest.approx(
        20.0 * math.log10((2.0 + alpha) / (2.0 - alpha)), rel=1e-9
    )
    assert m["disk_phase_margin_deg"] == pytest.approx(math.degrees(2.0 * math.atan(alpha / 2.0)), rel=1e-9)
    lo, hi = m["disk_gain_range"]
    assert lo == pytest.approx((2.0 - alpha) / (2.0 + alpha)) and hi == pytest.approx(1.0 / lo)
    # disk margins are never larger than the classical ones
    assert m["disk_gain_margin_db"] <= abs(m["gain_margin_db"]) + 1e-9
    assert m["disk_phase_margin_deg"] <= m["phase_margin_deg"] + 1e-9
    # alpha = 1 / max_w |S - 1/2|, computed independently on a dense grid
    w = np.logspace(-3, 3, 60001)
    Lj = L(1j * w)
    alpha_ref = 1.0 / np.max(np.abs(1.0 / (1.0 + Lj) - 0.5))
    assert alpha == pytest.approx(alpha_ref, rel=1e-5)
    # and never above python-control's own grid minimum (we only refine)
    assert alpha <= ct.disk_margins(L, default_omega(L))[0] + 1e-12


def test_python_control_reference_siso_disk_margin():
    """python-control's own test case: L = 25/(s^3 + 10 s^2 + 10 s + 10): 0.46, 4.05 dB, 25.8 deg."""
    m = loop_margins(ct.tf(25, [1, 10, 10, 10]))
    assert m["disk_margin"] == pytest.approx(0.46, abs=0.01)
    assert m["disk_gain_margin_db"] == pytest.approx(4.05, abs=0.05)
    assert m["disk_phase_margin_deg"] == pytest.approx(25.8, abs=0.1)


def test_skew_one_disk_margin_is_nyquist_distance_to_minus_one():
    L = third_order(math.sqrt(10.0))
    m1 = loop_margins(L, skew=1.0)
    m0 = loop_margins(L)
    assert m1["disk_margin"] == pytest.approx(m0["stability_margin"], rel=1e-5)  # 1/max|S| = min|1+L|


def test_disk_margin_to_gain_phase_matches_python_control():
    L = ct.tf(25, [1, 10, 10, 10])
    w = np.logspace(-1, 2, 301)
    for skew in (-0.5, 0.0, 0.5):
        dm, dgm, dpm = ct.disk_margins(L, w, skew=skew, returnall=True)
        for i in (0, 150, 300):
            conv = disk_margin_to_gain_phase(float(dm[i]), skew)
            assert conv["disk_gain_margin_db"] == pytest.approx(dgm[i], rel=1e-9)
            assert conv["disk_phase_margin_deg"] == pytest.approx(dpm[i], rel=1e-9)


# ------------------------------------------------------------------ disk margins, MIMO


def test_diagonal_mimo_multiloop_margin_is_min_of_channels():
    L1, L2 = third_order(math.sqrt(10.0)), integrator_lag(10.0, 0.1)
    Ld = ct.append(ct.ss(L1), ct.ss(L2))
    mm = multiloop_disk_margins(Ld)
    a1, a2 = loop_margins(L1)["disk_margin"], loop_margins(L2)["disk_margin"]
    assert mm["disk_margin"] == pytest.approx(min(a1, a2), rel=1e-6)
    lat = mm["loop_at_a_time"]
    assert lat[0]["disk_margin"] == pytest.approx(a1, rel=1e-6)
    assert lat[1]["disk_margin"] == pytest.approx(a2, rel=1e-6)
    assert lat[0]["phase_margin_deg"] == pytest.approx(math.degrees(math.atan(1.0 / 3.0)), abs=1e-6)


@pytest.fixture(scope="module")
def satellite_margins():
    return multiloop_disk_margins(satellite(10.0))


def test_spinning_satellite_loop_at_a_time_margins_look_perfect(satellite_margins):
    for ch in satellite_margins["loop_at_a_time"]:  # each loop is 1/s
        assert ch["crossover_rad_s"] == pytest.approx(1.0, rel=1e-6)
        assert ch["phase_margin_deg"] == pytest.approx(90.0, abs=1e-6)
        assert ch["gain_margin_db"] == math.inf
        assert ch["disk_margin"] == 2.0 and ch["disk_gain_margin_db"] == math.inf


def test_spinning_satellite_multiloop_disk_margin_closed_form(satellite_margins):
    a = 10.0
    alpha = 2.0 * (math.sqrt(a * a + 1.0) - a)
    m = satellite_margins
    assert m["closed_loop_stable"]
    assert m["disk_margin"] == pytest.approx(alpha, rel=1e-6)  # 0.099751
    assert m["disk_margin_rad_s"] == pytest.approx(math.sqrt(a * a + 1.0) - a, rel=0.02)  # 0.0499
    assert m["disk_gain_margin_db"] == pytest.approx(20.0 * math.log10((2 + alpha) / (2 - alpha)), rel=1e-5)
    assert m["disk_gain_margin_db"] == pytest.approx(0.867, abs=1e-3)
    assert m["disk_phase_margin_deg"] == pytest.approx(5.711, abs=1e-3)


def test_spinning_satellite_transfer_function_form_gives_the_same_margins(satellite_margins):
    """S&P's transfer-matrix form 1/(s^2+a^2) [[s-a^2, a(s+1)], [-a(s+1), s-a^2]]."""
    a = 10.0
    d = [1.0, 0.0, a * a]
    G = ct.tf([[[1.0, -a * a], [a, a]], [[-a, -a], [1.0, -a * a]]], [[d, d], [d, d]])
    m = multiloop_disk_margins(G)
    assert m["disk_margin"] == pytest.approx(satellite_margins["disk_margin"], rel=1e-9)
    assert [c["phase_margin_deg"] for c in m["loop_at_a_time"]] == pytest.approx([90.0, 90.0])


def test_spinning_satellite_real_gain_perturbations(satellite_margins):
    a = 10.0
    P = satellite(a)

    def max_cl_real(f1: float, f2: float) -> float:
        # gain f_i at plant input i, K = I
        return float(np.max(ct.feedback(P * ct.ss([], [], [], np.diag([f1, f2])), np.eye(2)).poles().real))

    # S&P: eps1 = -eps2 = 1/sqrt(a^2 + 1) puts a closed-loop pole at s = 0 ...
    eps = 1.0 / math.sqrt(a * a + 1.0)
    assert abs(max_cl_real(1 + eps, 1 - eps)) < 1e-9
    assert max_cl_real(1 + 1.01 * eps, 1 - 1.01 * eps) > 0.0
    # ... and lies (just) outside the guaranteed multiloop disk gain range
    lo, hi = satellite_margins["disk_gain_range"]
    assert 1 - eps < lo < 1 < hi
    # the w = 0 disk alpha0 = 1/sqrt(a^2 + 1/4) is tight for the real gains diag(g, 1/g)
    alpha0 = 1.0 / math.sqrt(a * a + 0.25)
    g = (2 + alpha0) / (2 - alpha0)
    assert abs(max_cl_real(g, 1 / g)) < 1e-9
    assert max_cl_real(1 + 0.99 * (g - 1), 1 / (1 + 0.99 * (g - 1))) < 0.0
    assert max_cl_real(1 + 1.01 * (g - 1), 1 / (1 + 1.01 * (g - 1))) > 0.0
    # every pair of real gains inside the multiloop disk range is stable
    rng = np.random.default_rng(0)
    for f1, f2 in rng.uniform(lo, hi, size=(100, 2)):
        assert max_cl_real(f1, f2) < 0.0


def test_python_control_reference_mimo_disk_margin():
    """python-control / MathWorks diskmargin example: satellite with K = [[1, -2], [0, 1]],
    multiloop disk margin quoted as 0.3754 (python-control tests/margin_test.py)."""
    P = satellite(10.0)
    K = ct.ss([], [], [], [[1.0, -2.0], [0.0, 1.0]])
    mi = multiloop_disk_margins(K * P)  # plant input
    mo = multiloop_disk_margins(P * K)  # plant output
    assert mi["disk_margin"] == pytest.approx(0.3754, abs=0.005)
    assert mo["disk_margin"] == pytest.approx(mi["disk_margin"], rel=1e-6)


def test_mimo_input_validation():
    with pytest.raises(ValueError):
        loop_margins(satellite())  # MIMO -> use multiloop_disk_margins
    with pytest.raises(ValueError):
        multiloop_disk_margins(ct.ss(-np.eye(2), np.eye(2), np.ones((1, 2)), np.zeros((1, 2))))
    with pytest.raises(TypeError):
        loop_margins("not a system")


# ------------------------------------------------------------------ bode data, plotting


def test_bode_data_known_values():
    mag, ph = bode_data(third_order(1.0), [0.01, math.sqrt(2.0), 100.0])
    assert mag[1] == pytest.approx(1.0 / 6.0, rel=1e-12)
    assert ph[1] == pytest.approx(-math.pi, rel=1e-12)  # unwrapped: starts near -pi/2
    assert ph[0] == pytest.approx(-math.pi / 2, abs=0.02) and ph[2] < -math.pi
    mag2, ph2 = bode_data(satellite(), [0.1, 1.0])
    assert mag2.shape == (2, 2, 2) and ph2.shape == (2, 2, 2)


def test_nichols_plot_writes_png(tmp_path):
    loops = {
        "third_order": third_order(math.sqrt(10.0)),
        "integrator_lag": integrator_lag(10.0, 0.1),  # infinite GM
        "pid_plant": _stable_loops()["pid_plant"],
    }
    out = nichols_plot(loops, tmp_path / "sub" / "nichols.png")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    import matplotlib.image as mpimg

    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 300
    assert np.std(img[..., :3]) > 0.01  # not blank


def test_json_safe():
    d = {
        "a": math.inf,
        "b": -math.inf,
        "c": math.nan,
        "d": (1.0, np.float64(2.0)),
        "e": np.array([1, 2]),
        "f": np.bool_(True),
        "g": [{"h": math.inf}],
    }
    out = json_safe(d)
    assert out == {
        "a": "inf",
        "b": "-inf",
        "c": None,
        "d": [1.0, 2.0],
        "e": [1, 2],
        "f": True,
        "g": [{"h": "inf"}],
    }
    json.dumps(out, allow_nan=False)


def test_own_mu_bound_matches_slicot_where_ab13md_returns():
    """The MIMO disk margin uses our D-scaled mu upper bound (slycot's ab13md hangs on some of the
    helicopter's 4x4 loops); on the spinning satellite and a random 3x3 loop it must agree with
    control.disk_margins (SLICOT ab13md) frequency by frequency."""
    from autopilot.control.design.margins import _alpha_curve

    w = np.logspace(-2, 2, 25)
    rng = np.random.default_rng(3)
    A = -np.diag(rng.uniform(0.5, 3.0, 4))
    sys3 = ct.ss(A, rng.normal(size=(4, 3)), rng.normal(size=(3, 4)), np.zeros((3, 3)))
    for L in (satellite(10.0), sys3):
        ours = _alpha_curve(L, w, 0.0)
        ref = np.asarray(ct.disk_margins(L, w, skew=0.0, returnall=True)[0], dtype=float)
        assert np.allclose(ours, ref, rtol=2e-3), (ours, ref)


# ----------------------------------------------------------------------------- analysis.gain_margins


def _closed_loop_is_stable(L) -> bool:
    return bool(np.all(np.real(ct.poles(ct.feedback(L, 1))) < 0))


def test_gain_margins_upward_from_a_third_order_loop():
    """k / (s (s + 1) (s + 2)): one -180 deg crossing at sqrt(2) rad/s with |L| = k / 6, so the loop
    tolerates a gain rise by 6 / k and any gain drop (no crossing with |L| > 1)."""
    from autopilot.control.design.analysis import OMEGA, gain_margins

    for k in (1.0, 4.0):
        up, down = gain_margins(third_order(k), OMEGA)
        assert up == pytest.approx(20 * math.log10(6.0 / k), abs=0.01)
        assert down == math.inf
        assert _closed_loop_is_stable(third_order(k * 10 ** (0.99 * up / 20)))
        assert not _closed_loop_is_stable(third_order(k * 10 ** (1.01 * up / 20)))
    assert gain_margins(ct.tf([1.0], [1.0, 1.0]), OMEGA) == (math.inf, math.inf)   # phase never reaches -180


def test_gain_margins_of_a_conditionally_stable_loop():
    """L = k (s + 1)^2 / (s^3 (s/20 + 1)^2): the phase -270 + 2 atan w - 2 atan(w/20) crosses -180 deg at
    w^2 - 19 w + 20 = 0 (w = 1.118 and 17.88 rad/s).  At the lower crossing |L| > 1 (a gain *drop* makes
    the loop unstable), at the upper |L| < 1 (a gain rise does): both margins, from their closed forms,
    and the closed loop goes unstable just beyond each."""
    from autopilot.control.design.analysis import OMEGA, gain_margins

    k = 4.0

    def L(kk):
        return ct.tf([kk, 2 * kk, kk], np.polymul([1.0, 0.0, 0.0, 0.0], np.polymul([1 / 20, 1.0], [1 / 20, 1.0])))

    def mag(w):
        return k * (1 + w * w) / (w**3 * (1 + w * w / 400.0))

    w_lo, w_hi = (19 - math.sqrt(19**2 - 80)) / 2, (19 + math.sqrt(19**2 - 80)) / 2
    up, down = gain_margins(L(k), OMEGA)
    assert up == pytest.approx(-20 * math.log10(mag(w_hi)), abs=0.02)
    assert down == pytest.approx(20 * math.log10(mag(w_lo)), abs=0.02)
    assert _closed_loop_is_stable(L(k))
    for factor_db, stable in ((0.98 * up, True), (1.02 * up, False), (-0.98 * down, True), (-1.02 * down, False)):
        assert _closed_loop_is_stable(L(k * 10 ** (factor_db / 20))) is stable, factor_db


def test_gain_margins_ignore_phase_wraps():
    """400 / (s + 1)^5: the phase runs from 0 to -450 deg and crosses -180 deg once (w = tan 36 deg, where
    |L| = 400 / (1 + w^2)^2.5 > 1: a downward margin).  Passing -360 deg (w = tan 72 deg, |L| ~ 1.13) is a
    wrap of the phase, not a -180 crossing, and must not count (it would give a 1 dB downward margin)."""
    from autopilot.control.design.analysis import OMEGA, gain_margins

    L = ct.tf([400.0], np.poly([-1.0] * 5))
    w180 = math.tan(math.radians(36.0))
    up, down = gain_margins(L, OMEGA)
    assert up == math.inf
    assert down == pytest.approx(20 * math.log10(400.0 / (1 + w180**2) ** 2.5), abs=0.02)
