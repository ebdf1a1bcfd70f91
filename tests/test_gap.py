"""Tests of sitl.analysis.gap: the gap metric and the Vinnicombe nu-gap.

Notation: P_a = 1/(s - a) (a real; a > 0 unstable, a = 0 an integrator), k/(s - a) likewise.
Known values used below, with where they come from:

* static gains p1, p2: both metrics equal the chordal distance |p1 - p2| / sqrt((1 + p1^2)(1 + p2^2))
  (the graph symbols are constants; the directed gap reaches its lower bound ||Gt2 G1|| with Q = G2' G1).
* nu-gap of first-order plants (Vinnicombe 2001, ch. 3, chordal distance): for 1/(s-a) vs 1/(s-b),
  |P1 - P2| = |a-b| / |(jw-a)(jw-b)| and |jw - a|^2 = w^2 + a^2, so
  kappa(w) = |a-b| / sqrt((w^2 + 1 + a^2)(w^2 + 1 + b^2)), largest at w = 0:
  nugap = |a-b| / sqrt((1+a^2)(1+b^2)) whenever the winding condition holds.
* gap of the same pair.  The normalised right graph symbol of 1/(s-a) is [(s-a); 1] / (s + alpha),
  alpha = sqrt(1 + a^2).  With Q = c (s+beta)/(s+alpha) in Hinf,
  |G1 - G2 Q|^2 (jw) = ((1-c)^2 x + (cb - a)^2) / (x + a^2),  x = w^2 + 1 >= 1,
  monotone in x, so its sup is the larger of h1 = (1-c)^2 (x -> inf) and h2 = ((1-c)^2 + (cb-a)^2)/(1+a^2)
  (x = 1).  h2 is smallest at c = (1+ab)/(1+b^2), where h2 = nugap^2 and h2 >= h1 iff |ab| <= 1.  Hence
  for |ab| <= 1:  gap = nugap = |a-b| / sqrt((1+a^2)(1+b^2))  (upper bound = lower bound).  For |ab| > 1 the
  family's best is at h1 = h2, c = 2a/(a+b):  gap <= |a-b| / |a+b|.  For an unstable pair (a, b > 0,
  ab > 1) this bound is attained -- confirmed independently below by minimising ||G1 - G2 Q|| directly over
  a 25-term Hinf basis for Q (test_gap_socp_crosscheck) -- e.g. 1/(s-1) vs 1/(s-1.1): gap = 1/21 >
  nugap = 0.047565.
* MATLAB gapmetric documentation (Robust Control Toolbox, "Compute Gap Metrics for Stable and Unstable
  Plant Models"): 1/(s-0.001) vs 1/(s+0.001) -> gap 0.0021, nugap 0.0020; (s+2)/(s^2+5s+10) vs
  (s+1)/(s^2+3s+10) -> gap 0.1391, nugap 0.1390.  MATLAB returns upper bounds ("gap - tol < gapexact <=
  gap", default tol 1e-3), so we check nugap to the printed digits and gap in [nugap, MATLAB's value].
  By the closed form above (ab = -1e-6) the exact values of the first example are both
  2e-3 / (1 + 1e-6) = 0.001999998.
* k/(s-1) vs k/(s+1) (scaling s of the MATLAB example): kappa(w) = 2k / (1 + k^2 + w^2), max 2k/(1+k^2).
  det(1 + P2~ P1) = ((s-1)^2 - k^2)/(s-1)^2 has zeros 1 +- k and the double pole 1, eta(P1) = 1,
  eta(P2) = eta_0(P2) = 0, so  wno + eta(P1) - eta(P2) - eta_0(P2) = (Z - P) + 1 = Z - 1  (wno counted as
  RHP zeros minus RHP poles).  k > 1: Z = 1, condition holds, nugap = 2k/(1+k^2);  k < 1: Z = 2, it
  fails and nugap = 1 although max kappa < 1.  k = 100 is the Astrom & Murray "Feedback Systems"
  (ch. 12, Vinnicombe metric) example 100/(s+1) vs 100/(s-1): 200/10001 = 0.019998 (the book quotes 0.02;
  for 100/(s+1) vs 100/((s+1)(0.025s+1)^2) it quotes 0.89).
* k1/(s+1) vs k2/(s+1), k1, k2 > 0: kappa^2 = (k1-k2)^2 x / ((x+k1^2)(x+k2^2)), x = 1 + w^2, maximal at
  x = k1 k2, so nugap = |k1-k2|/(k1+k2) if k1 k2 >= 1, else |k1-k2|/sqrt((1+k1^2)(1+k2^2)) (w = 0).
* Block-diagonal plants: the graph symbol of diag(Pa, Pb) is (after permuting rows) diag(Ga, Gb), so
  || diag(G1a, G1b) - diag(G2a, G2b) Q || >= || G1a - G2a Q11 || >= dg(Pa1, Pa2) for every Q, and block
  diagonal Q attain the max: the gap of a block-diagonal pair is the max of the blockwise gaps (always).
  The chordal distance is also blockwise, but the winding numbers *add* over blocks: nugap(diag) is the max
  of the blockwise nu-gaps when every block satisfies its winding condition, and NOT in general -- two
  blocks failing in opposite directions give a block-diagonal pair that satisfies it (tested below).
"""

from __future__ import annotations

import math

import control
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.optimize import minimize

from sitl.analysis import gap as G
from sitl.analysis.gap import descriptor_to_ss, gap, gap_metrics, nugap

GRAV = 3.71  # Mars


# --------------------------------------------------------------------------------------- helpers
def fo(a: float, k: float = 1.0):
    """k / (s - a)."""
    return np.array([[a]]), np.array([[1.0]]), np.array([[k]]), np.zeros((1, 1))


def tf(num, den):
    s = control.ss(control.tf(num, den))
    return tuple(np.asarray(x, dtype=float) for x in (s.A, s.B, s.C, s.D))


def static(K):
    K = np.atleast_2d(np.asarray(K, dtype=float))
    p, m = K.shape
    return np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0)), K


def blkdiag(*syss):
    A = sla.block_diag(*[s[0] for s in syss])
    B = sla.block_diag(*[s[1] for s in syss])
    C = sla.block_diag(*[s[2] for s in syss])
    D = sla.block_diag(*[s[3] for s in syss])
    return A, B, C, D


def chordal(a, b):
    return abs(a - b) / np.sqrt((1 + a * a) * (1 + b * b))


def evalp(sys, s):
    """C (sI - A)^-1 B + D at the complex points s (any shape (k,))."""
    A, B, C, D = sys
    n = A.shape[0]
    s = np.asarray(s, dtype=complex)
    if n == 0:
        return np.broadcast_to(D, (len(s), *D.shape)).astype(complex)
    X = np.linalg.solve(s[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (len(s), *B.shape)).astype(complex))
    return D + C @ X


def _weights(P):
    """(I + P P^*)^-1/2 and (I + P^* P)^-1/2 from the SVD P = U S V^* (exact, and safe for huge |P|)."""
    U, sv, Vh = np.linalg.svd(P, full_matrices=True)
    p, m = P.shape[1:]
    dl = np.ones((len(P), p))
    dr = np.ones((len(P), m))
    dl[:, :len(sv[0])] = dr[:, :len(sv[0])] = 1.0 / np.sqrt(1.0 + sv ** 2)
    V = np.swapaxes(Vh.conj(), -1, -2)
    return (U * dl[:, None, :]) @ np.swapaxes(U.conj(), -1, -2), (V * dr[:, None, :]) @ Vh


def brute_kappa(sys1, sys2, w):
    """Chordal distance straight from the definition, from P1(jw), P2(jw):
    sigma_max((I + P2 P2^*)^-1/2 (P2 - P1) (I + P1^* P1)^-1/2)."""
    P1, P2 = evalp(sys1, 1j * w), evalp(sys2, 1j * w)
    Wl = _weights(P2)[0]
    Wr = _weights(P1)[1]
    return np.linalg.svd(Wl @ (P2 - P1) @ Wr, compute_uv=False)[:, 0]


def brute_winding_ok(sys1, sys2, eps=1e-3):
    """wno det(I + P2~ P1) + eta(P1) - eta(P2) - eta_0(P2) == 0, evaluated on the contour Re s = eps
    (i.e. indented to the right of every imaginary-axis pole), phase unwrapped on a dense grid."""
    wpos = np.geomspace(1e-7, 1e6, 60001)
    w = np.concatenate([-wpos[::-1], [0.0], wpos])
    s = eps + 1j * w
    P1 = evalp(sys1, s)
    P2t = np.swapaxes(evalp(sys2, -s), -1, -2)  # P2~(s) = P2(-s)^T
    m = P1.shape[2]
    g = np.linalg.det(np.eye(m) + P2t @ P1)
    ph = np.angle(g)
    dph = np.angle(np.exp(1j * np.diff(np.concatenate([ph, ph[:1]]))))  # close the contour at infinity
    assert np.max(np.abs(dph)) < 1.0, "grid too coarse for the phase"
    wno = -int(round(np.sum(dph) / (2 * np.pi)))  # RHP zeros minus RHP poles (clockwise D-contour)
    l1, l2 = np.linalg.eigvals(sys1[0]), np.linalg.eigvals(sys2[0])
    eta1 = int(np.sum(l1.real > eps))
    eta2 = int(np.sum(l2.real > eps))
    eta02 = int(np.sum(np.abs(l2.real) <= eps))
    return wno + eta1 - eta2 - eta02 == 0


def brute_nugap(sys1, sys2, w=None):
    if w is None:
        w = np.geomspace(1e-4, 1e4, 8001)
    k = float(np.max(brute_kappa(sys1, sys2, w)))
    return k if brute_winding_ok(sys1, sys2) else 1.0


def directed_gap_socp(sys1, sys2, a=1.0, nq=25, nw=300):
    """Independent estimate of dg(P1, P2) = inf_Q ||G1 - G2 Q||_inf for SISO plants, straight from the
    definition: Q = sum_k q_k ((s-a)/(s+a))^k (real q, a dense basis of the disc algebra), the sup over
    a grid uniform on the unit circle z = (jw-a)/(jw+a); min t s.t. |G1 - G2 Q|(jw_i) <= t, a convex
    second-order-cone programme, solved by SLSQP.  Returns (optimal t on the grid, the q found)."""
    f1, f2 = G._factors(G._as_ss(sys1, "1"), "1"), G._factors(G._as_ss(sys2, "2"), "2")

    def parts(w):
        z = (1j * w - a) / (1j * w + a)
        G1 = G._freqresp(f1.right, w)[:, :, 0]
        G2 = G._freqresp(f2.right, w)[:, :, 0]
        Phi = z[:, None] ** np.arange(nq)[None, :]
        c = np.concatenate([G1.real, G1.imag], axis=1)
        E = np.zeros((len(w), 4, nq))
        for i in range(2):
            prod = G2[:, i:i + 1] * Phi
            E[:, i, :], E[:, 2 + i, :] = prod.real, prod.imag
        return c, E

    c, E = parts(a * np.tan((np.arange(nw) + 0.5) * np.pi / nw / 2))

    def res(q):
        return c - np.einsum("wik,k->wi", E, q)

    q0 = np.linalg.lstsq(E.reshape(-1, nq), c.ravel(), rcond=None)[0]
    x0 = np.r_[q0, np.max(np.linalg.norm(res(q0), axis=1))]
    cons = {"type": "ineq",
            "fun": lambda x: x[-1] ** 2 - np.sum(res(x[:-1]) ** 2, axis=1),
            "jac": lambda x: np.hstack([2 * np.einsum("wi,wik->wk", res(x[:-1]), E),
                                        2 * x[-1] * np.ones((nw, 1))])}
    sol = minimize(lambda x: x[-1], x0, jac=lambda x: np.r_[np.zeros(nq), 1.0], constraints=[cons],
                   method="SLSQP", options={"maxiter": 500, "ftol": 1e-13})
    q = sol.x[:-1]
    # the Q found, checked on a much finer grid: an (almost rigorous) upper bound of dg
    cf, Ef = parts(a * np.tan((np.arange(20 * nw) + 0.5) * np.pi / (20 * nw) / 2))
    ub = float(np.max(np.linalg.norm(cf - np.einsum("wik,k->wi", Ef, q), axis=1)))
    return float(sol.x[-1]), ub


# --------------------------------------------------------------------------------- a hover model
def hover_model(**changes):
    """9-state, 4-input Mars-helicopter hover model in descriptor form M xdot = F x + G u, C = I.

    x = [u v w phi theta psi p q r], u = [collective, longitudinal cyclic, lateral cyclic, pedal].
    Speed-stability derivatives Mu > 0, Lv < 0 with rotor damping give the two unstable oscillatory hover
    modes; psi is a pure integrator (pole at 0); small yaw damping Nr gives a pole near 0; an Ixz-like
    product of inertia couples p and r through M."""
    d = dict(Xu=-0.02, Yv=-0.02, Zw=-0.25, Lv=-1.3, Lp=-2.8, Lq=0.08, Mu=1.2, Mq=-2.6, Mp=-0.08,
             Nw=-0.12, Nr=-0.015, Zc=-20.0, Xlon=-0.08, Ylat=0.08, Llat=420.0, Mlon=380.0, Nped=75.0,
             Ncol=-4.0, Ixz=0.05, Npsi=0.0)
    d.update(changes)
    u, v, w, phi, th, psi, p, q, r = range(9)
    F = np.zeros((9, 9))
    Gm = np.zeros((9, 4))
    F[u, u], F[u, th] = d["Xu"], -GRAV
    F[v, v], F[v, phi] = d["Yv"], GRAV
    F[w, w] = d["Zw"]
    F[phi, p] = F[th, q] = F[psi, r] = 1.0
    F[psi, psi] = d["Npsi"]
    F[p, v], F[p, p], F[p, q] = d["Lv"], d["Lp"], d["Lq"]
    F[q, u], F[q, q], F[q, p] = d["Mu"], d["Mq"], d["Mp"]
    F[r, w], F[r, r] = d["Nw"], d["Nr"]
    Gm[w, 0], Gm[r, 0] = d["Zc"], d["Ncol"]
    Gm[u, 1], Gm[q, 1] = d["Xlon"], d["Mlon"]
    Gm[v, 2], Gm[p, 2] = d["Ylat"], d["Llat"]
    Gm[r, 3] = d["Nped"]
    M = np.eye(9)
    M[p, r] = M[r, p] = -d["Ixz"]
    return descriptor_to_ss(M, F, Gm)


HOVER_PERTURBED = dict(Lv=-1.3 * 1.02, Mu=1.2 * 0.98, Lp=-2.8 * 1.03, Mq=-2.6 * 0.97, Nr=-0.015 * 1.1,
                       Llat=420.0 * 1.02, Mlon=380.0 * 0.99, Zw=-0.25 * 1.05)


# ------------------------------------------------------------------------------------------ tests
def test_descriptor_to_ss():
    rng = np.random.default_rng(3)
    M = np.eye(4) + 0.1 * rng.normal(size=(4, 4))
    F, Gm = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    A, B, C, D = descriptor_to_ss(M, F, Gm)
    np.testing.assert_allclose(M @ A, F, atol=1e-12)
    np.testing.assert_allclose(M @ B, Gm, atol=1e-12)
    np.testing.assert_array_equal(C, np.eye(4))
    np.testing.assert_array_equal(D, np.zeros((4, 2)))
    with pytest.raises(ValueError):
        descriptor_to_ss(np.zeros((4, 4)), F, Gm)
    with pytest.raises(ValueError):
        descriptor_to_ss(M, F, Gm[:3])


@pytest.mark.parametrize("p1,p2", [(0.0, 1.0), (1.0, 2.0), (-3.0, 0.5), (10.0, 10.5), (0.3, 0.3)])
def test_static_gains(p1, p2):
    expected = chordal(p1, p2)
    g, nu = gap_metrics(static(p1), static(p2))
    assert nu == pytest.approx(expected, abs=1e-9)
    assert g == pytest.approx(expected, abs=1e-6)
    # the same constant written with a (stable, observable, uncontrollable-free) state
    g2, nu2 = gap_metrics((np.array([[-1.0]]), np.array([[1.0]]), np.array([[0.0]]), np.array([[p1]])),
                          static(p2))
    assert nu2 == pytest.approx(expected, abs=1e-9) and g2 == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("a,b", [
    (0.001, -0.001),   # MATLAB gapmetric doc example (unstable vs stable)
    (0.0, -0.1),       # 1/s vs 1/(s+0.1)
    (0.0, 0.1),        # 1/s vs 1/(s-0.1)
    (0.5, 0.7),        # two unstable plants, ab < 1
    (0.8, 1.25),       # ab = 1: both closed forms coincide
    (-1.0, 0.5),
    (-1.0, -1.1),      # two stable plants
])
def test_first_order_closed_form_gap_equals_nugap(a, b):
    expected = abs(a - b) / np.sqrt((1 + a * a) * (1 + b * b))
    g, nu = gap_metrics(fo(a), fo(b))
    assert nu == pytest.approx(expected, abs=1e-9)
    if abs(a * b) <= 1.0:
        assert g == pytest.approx(expected, abs=1e-6)
    else:
        assert expected - 1e-9 <= g <= abs(a - b) / abs(a + b) + 1e-6


@pytest.mark.parametrize("a,b", [(1.0, 1.1), (2.0, 3.0), (0.9, 1.2), (3.0, 3.3)])
def test_unstable_pair_gap_exceeds_nugap(a, b):
    g, nu = gap_metrics(fo(a), fo(b))
    assert nu == pytest.approx(abs(a - b) / np.sqrt((1 + a * a) * (1 + b * b)), abs=1e-9)
    assert g == pytest.approx(abs(a - b) / (a + b), abs=1e-6)
    assert g > nu + 1e-5


# two unstable second-order pairs (complex and real poles) with gap clearly above the nu-gap
UNSTABLE2_COMPLEX = (tf([-0.96, 1.6], [1, -2.86, 4.43]), tf([-1.0, 1.05], [1, -2.89, 4.08]))
UNSTABLE2_REAL = (tf([0.19, -0.021], [1, -1.92, 0.141]), tf([0.21, -0.020], [1, -1.97, 0.214]))


@pytest.mark.parametrize("s1,s2,a", [(fo(1.0), fo(1.1), 1.0), (fo(2.0), fo(3.0), 2.0),
                                     (*UNSTABLE2_COMPLEX, 1.0), (*UNSTABLE2_REAL, 0.3)])
def test_gap_socp_crosscheck(s1, s2, a):
    """The bisection result against the definition inf_Q ||G1 - G2 Q|| optimised directly over Q."""
    g, nu = gap_metrics(s1, s2)
    assert g > nu + 5e-5
    for x, y in [(s1, s2), (s2, s1)]:
        t, ub = directed_gap_socp(x, y, a=a)
        assert t <= g + 1e-6          # grid problem: its optimum cannot exceed the true directed gap
        assert g <= ub + 1e-6         # the Q found is feasible: dg <= its norm
        assert ub - t < 1e-5


def test_directed_gaps_agree():
    """Georgiou (1988): if dg(P1, P2) < 1 then dg(P2, P1) = dg(P1, P2)."""
    rng = np.random.default_rng(7)
    for _ in range(5):
        A = rng.normal(size=(3, 3))
        s1 = (A, rng.normal(size=(3, 2)), rng.normal(size=(2, 3)), np.zeros((2, 2)))
        s2 = (A + 0.2 * rng.normal(size=(3, 3)), s1[1], s1[2], 0.1 * rng.normal(size=(2, 2)))
        f1, f2 = G._prepare(s1, s2)
        ns = G._peak_gain(G._series(f1.right, f2.left))
        d12, d21 = G._directed_gap(f1, f2, ns), G._directed_gap(f2, f1, ns)
        if max(d12, d21) < 1 - 1e-6:
            assert d12 == pytest.approx(d21, abs=2e-6)


@pytest.mark.parametrize("k", [2.0, 5.0, 100.0])
def test_k_unstable_vs_stable_winding_ok(k):
    g, nu = gap_metrics(fo(1.0, k), fo(-1.0, k))
    assert nu == pytest.approx(2 * k / (1 + k * k), abs=1e-9)
    assert nu - 1e-9 <= g <= 1.0


@pytest.mark.parametrize("k", [0.2, 0.5, 0.9])
def test_k_unstable_vs_stable_winding_fails(k):
    kmax = 2 * k / (1 + k * k)
    w = np.geomspace(1e-4, 1e3, 2000)
    assert np.max(brute_kappa(fo(1.0, k), fo(-1.0, k), w)) == pytest.approx(kmax, rel=1e-6)
    assert not brute_winding_ok(fo(1.0, k), fo(-1.0, k))
    g, nu = gap_metrics(fo(1.0, k), fo(-1.0, k))
    assert nu == 1.0 and kmax < 0.995
    assert g == pytest.approx(1.0, abs=1e-6)   # nugap <= gap <= 1
    # nu-gap restricted to a frequency grid: the winding condition still applies
    assert nugap(fo(1.0, k), fo(-1.0, k), freqs=w) == 1.0


def test_unstable_vs_mirrored_stable_is_one():
    # 1/(s-1) vs 1/(s+1): P1(0) = -1, P2(0) = 1 so kappa(0) = 1 (det(1 + P2~ P1) vanishes at s = 0)
    g, nu = gap_metrics(fo(1.0), fo(-1.0))
    assert nu == 1.0 and g == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize("k1,k2", [(2.0, 3.0), (1.0, 1.5), (0.2, 0.3), (0.5, 1.5)])
def test_k_over_s_plus_1_family(k1, k2):
    if k1 * k2 >= 1:
        expected = abs(k1 - k2) / (k1 + k2)
    else:
        expected = abs(k1 - k2) / np.sqrt((1 + k1 ** 2) * (1 + k2 ** 2))
    g, nu = gap_metrics(fo(-1.0, k1), fo(-1.0, k2))
    assert nu == pytest.approx(expected, abs=1e-9)
    assert nu - 1e-9 <= g <= 1.0


def test_matlab_documentation_examples():
    g, nu = gap_metrics(tf([1], [1, -0.001]), tf([1], [1, 0.001]))
    assert round(nu, 4) == 0.0020 and nu == pytest.approx(0.002 / (1 + 1e-6), abs=1e-10)
    assert nu - 1e-9 <= g <= 0.0021
    g, nu = gap_metrics(tf([1, 2], [1, 5, 10]), tf([1, 1], [1, 3, 10]))
    assert abs(nu - 0.1390) <= 1e-4
    assert nu - 1e-9 <= g <= 0.1391 + 1e-6


def test_astrom_murray_example():
    P1 = tf([100], [1, 1])
    P2 = tf([100], np.polymul([1, 1], np.polymul([0.025, 1], [0.025, 1])))
    P3 = tf([100], [1, -1])
    assert round(nugap(P1, P2), 2) == 0.89
    assert nugap(P1, P3) == pytest.approx(200 / 10001, abs=1e-9)


def _random_pairs():
    rng = np.random.default_rng(11)
    out = []
    for n1, n2, p, m, scale in [(3, 3, 2, 2, 0.1), (4, 3, 3, 2, 0.3), (2, 4, 1, 3, 0.5), (5, 5, 2, 2, 1.0)]:
        A1 = rng.normal(size=(n1, n1))
        s1 = (A1, rng.normal(size=(n1, m)), rng.normal(size=(p, n1)), 0.2 * rng.normal(size=(p, m)))
        if n1 == n2:
            s2 = (A1 + scale * rng.normal(size=(n1, n1)), s1[1] + scale * rng.normal(size=(n1, m)), s1[2],
                  s1[3])
        else:
            s2 = (rng.normal(size=(n2, n2)), rng.normal(size=(n2, m)), rng.normal(size=(p, n2)),
                  0.2 * rng.normal(size=(p, m)))
        out.append((s1, s2))
    return out


@pytest.mark.parametrize("s1,s2", _random_pairs())
def test_metric_properties_and_bruteforce(s1, s2):
    g12, nu12 = gap_metrics(s1, s2)
    g21, nu21 = gap_metrics(s2, s1)
    assert 0.0 <= nu12 <= 1.0 and 0.0 <= g12 <= 1.0
    assert nu12 == pytest.approx(nu21, abs=1e-8)
    assert g12 == pytest.approx(g21, abs=2e-6)
    assert nu12 <= g12 + 1e-6                           # Vinnicombe: nugap <= gap
    for s in (s1, s2):
        g0, nu0 = gap_metrics(s, s)
        assert nu0 < 1e-9 and g0 < 1e-6
    ref = brute_nugap(s1, s2)
    if ref < 1.0:
        assert ref - 1e-9 <= nu12 <= ref + 1e-3       # grid max <= true sup, and close to it
    else:
        assert nu12 == 1.0


def test_imaginary_axis_poles():
    integ = fo(0.0)
    assert gap_metrics(integ, integ) == pytest.approx((0.0, 0.0), abs=1e-6)
    # poles straddling the axis by 1e-9 are 2e-9 apart in both metrics (closed form, ab ~ 0)
    g, nu = gap_metrics(fo(1e-9), fo(-1e-9))
    assert nu == pytest.approx(2e-9, abs=1e-12) and g < 1e-6
    # double integrator, undamped oscillators: compare with the definition evaluated directly
    cases = [(tf([1], [1, 0, 0]), tf([1.1], [1, 0, 0])),
             (tf([1], [1, 0, 1]), tf([1], [1, 0, 1.1])),
             (tf([1], [1, 0, 1]), tf([1], [1, 0.05, 1])),
             (tf([1], [1, 0]), tf([2], [1, 0]))]
    for s1, s2 in cases:
        g, nu = gap_metrics(s1, s2)
        w = np.geomspace(1e-3, 1e3, 20001)
        w = w[np.min(np.abs(w[:, None] - np.array([1.0, np.sqrt(1.1)])[None]), axis=1) > 1e-6]
        ref = brute_nugap(s1, s2, w)
        assert ref - 1e-9 <= nu <= ref + 1e-3
        assert nu <= g + 1e-6
    # 1/s vs 2/s: kappa = w / sqrt((w^2+1)(w^2+4)), max 1/3 at w = sqrt(2)
    assert nugap(tf([1], [1, 0]), tf([2], [1, 0])) == pytest.approx(1 / 3, abs=1e-9)


def test_mimo_block_diagonal():
    blocks1 = [fo(1.0), fo(-1.0, 2.0), tf([1, 2], [1, 5, 10])]
    blocks2 = [fo(1.1), fo(-1.0, 3.0), tf([1, 1], [1, 3, 10])]
    res = [gap_metrics(a, b) for a, b in zip(blocks1, blocks2, strict=True)]
    assert all(nu < 1 for _, nu in res)
    g, nu = gap_metrics(blkdiag(*blocks1), blkdiag(*blocks2))
    assert g == pytest.approx(max(r[0] for r in res), abs=2e-6)
    assert nu == pytest.approx(max(r[1] for r in res), abs=1e-9)
    # non-square blocks: a 2x1 block and a 1x1 block make a 3x2 plant
    col1 = (np.array([[-0.5]]), np.array([[1.0]]), np.array([[1.0], [0.3]]), np.zeros((2, 1)))
    col2 = (np.array([[-0.6]]), np.array([[1.0]]), np.array([[1.0], [0.35]]), np.zeros((2, 1)))
    ga, nua = gap_metrics(col1, col2)
    gb, nub = gap_metrics(fo(0.0), fo(-0.1))
    g, nu = gap_metrics(blkdiag(col1, fo(0.0)), blkdiag(col2, fo(-0.1)))
    assert g == pytest.approx(max(ga, gb), abs=2e-6)
    assert nu == pytest.approx(max(nua, nub), abs=1e-9)


def test_mimo_winding_numbers_add_over_blocks():
    """Each block fails its winding condition (nugap 1), in opposite directions, so the block-diagonal
    pair satisfies it: its nu-gap is max kappa = 2k/(1+k^2) = 0.8, while its gap is 1."""
    k = 0.5
    P1 = blkdiag(fo(1.0, k), fo(-1.0, k))
    P2 = blkdiag(fo(-1.0, k), fo(1.0, k))
    assert nugap(fo(1.0, k), fo(-1.0, k)) == 1.0 and nugap(fo(-1.0, k), fo(1.0, k)) == 1.0
    assert brute_winding_ok(P1, P2)
    g, nu = gap_metrics(P1, P2)
    assert nu == pytest.approx(0.8, abs=1e-9)
    assert nu == pytest.approx(brute_nugap(P1, P2), abs=1e-6)
    assert g == pytest.approx(1.0, abs=1e-6)


def test_hover_fixture():
    P = hover_model()
    ev = np.linalg.eigvals(P[0])
    assert np.min(np.abs(ev)) < 1e-12                                      # psi integrator
    assert np.sum((ev.real > 0) & (np.abs(ev.imag) > 0.5)) == 4           # two unstable oscillatory pairs
    assert np.any((ev.real < 0) & (ev.real > -0.05))                      # a pole near 0 (yaw damping)
    assert P[2].shape == (9, 9) and P[1].shape == (9, 4)
    g0, nu0 = gap_metrics(P, P)
    assert nu0 < 1e-9 and g0 < 1e-6
    P2 = hover_model(**HOVER_PERTURBED)
    g12, nu12 = gap_metrics(P, P2)
    g21, nu21 = gap_metrics(P2, P)
    assert 1e-4 < nu12 < 0.05 and 1e-4 < g12 < 0.05
    assert nu12 == pytest.approx(nu21, abs=1e-9) and g12 == pytest.approx(g21, abs=2e-6)
    assert nu12 <= g12 + 1e-6
    ref = brute_nugap(P, P2)
    assert ref - 1e-9 <= nu12 <= ref + 1e-4
    # the heading integrator nudged to either side of the axis: still close, not "1"
    Pp, Pm = hover_model(Npsi=1e-9), hover_model(Npsi=-1e-9)
    g, nu = gap_metrics(Pp, Pm)
    assert nu < 1e-6 and g < 1e-5
    assert nugap(Pp, P2) == pytest.approx(nu12, abs=1e-6)


def _count_work(monkeypatch) -> dict:
    """Wrap the gap module's work units to count them: Riccati solves (``_care``: two per normalised coprime
    factorisation, one per feasibility check of the gap's bisection), Hamiltonian iterations of the peak
    search, peak searches, frequency points evaluated."""
    counts = {"care": 0, "hamiltonian": 0, "peak": 0, "points": 0}
    for name, key in (("_care", "care"), ("_hamiltonian_freqs", "hamiltonian"), ("_peak_gain", "peak")):
        fun = getattr(G, name)

        def counted(*a, _fun=fun, _key=key, **k):
            counts[_key] += 1
            return _fun(*a, **k)

        monkeypatch.setattr(G, name, counted)
    sigma = G._sigma_max

    def points(sys, w):
        counts["points"] += len(w)
        return sigma(sys, w)

    monkeypatch.setattr(G, "_sigma_max", points)
    return counts


def test_work_on_9x4_models_is_bounded(monkeypatch):
    """The 9-state, 4-input case's cost, counted rather than timed (the wall time is ``bench/gap.py``'s figure):
    the nu-gap is one grid of at most 1200 points plus a Hamiltonian refinement that converges in a few of its 60
    allowed iterations; the gap of two nearby plants needs one feasibility check per directed gap (the lower
    bound is already feasible), and of two distant plants (the shipped Ingenuity and demonstrator models) no
    more than the bisection to GAP_TOL can take."""
    P, P2 = hover_model(), hover_model(**HOVER_PERTURBED)
    c = _count_work(monkeypatch)
    nugap(P, P2)
    assert c["peak"] == 1 and c["care"] == 4, c                   # two factorisations (two solves each)
    assert 1 <= c["hamiltonian"] <= 3 and c["points"] <= 1200 + 2 * 40, c
    c.update(dict.fromkeys(c, 0))
    gap(P, P2)
    assert c["peak"] == 2 and c["care"] == 4 + 2, c               # both directed gaps feasible at once
    assert c["hamiltonian"] <= 6 and c["points"] <= 2 * (1200 + 2 * 40), c

    from autopilot.hover_model import shipped_path
    from sitl.analysis.linear_model import LinearModel

    A, B = (LinearModel.load(shipped_path(v)).ss() for v in ("ingenuity", "demonstrator"))
    c.update(dict.fromkeys(c, 0))
    g = gap(A, B)
    steps = math.ceil(math.log2(1.0 / G.GAP_TOL))                  # bisection of [lb, hi] within [0, 1]
    assert 4 + 2 < c["care"] <= 4 + 2 * (1 + steps), c             # it did bisect, and no more than that
    assert c["peak"] == 2 and c["hamiltonian"] <= 6, c
    assert nugap(A, B) <= g + 1e-9 and g < 1.0                     # a gap, at least the nu-gap (a theorem)


def test_freqs_argument():
    P, P2 = hover_model(), hover_model(**HOVER_PERTURBED)
    w = np.geomspace(0.1, 100.0, 45)
    nu_w = nugap(P, P2, freqs=w)
    assert nu_w == pytest.approx(float(np.max(brute_kappa(P, P2, w))), abs=1e-12)
    assert nu_w <= nugap(P, P2) + 1e-12
    g, nu = gap_metrics(P, P2, freqs=w)
    assert nu == nu_w and g == pytest.approx(gap(P, P2), abs=1e-12)


def test_nonminimal_realisation_falls_back_to_minreal():
    # 1/(s+1) with an extra uncontrollable, unobservable integrator state: no stabilising Riccati solution
    nonmin = (np.diag([-1.0, 0.0]), np.array([[1.0], [0.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)))
    ref = gap_metrics(fo(-1.0), fo(-2.0))
    assert gap_metrics(nonmin, fo(-2.0)) == pytest.approx(ref, abs=1e-8)


def test_inputs():
    s = fo(-1.0)
    assert gap_metrics(control.ss(*s), s) == pytest.approx((0.0, 0.0), abs=1e-6)
    with pytest.raises(ValueError):
        gap_metrics(s, tf([1], [1, 1, 1]) + (None,))
    two_in = (np.array([[-1.0]]), np.array([[1.0, 1.0]]), np.array([[1.0]]), np.zeros((1, 2)))
    with pytest.raises(ValueError):
        nugap(s, two_in)
    with pytest.raises(ValueError):
        gap((np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.zeros((1, 1))), s)
