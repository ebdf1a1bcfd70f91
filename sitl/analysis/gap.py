"""Gap metric and Vinnicombe nu-gap between two continuous-time LTI systems.

python-control has neither; MATLAB's ``gapmetric`` returns both.  This module is self-contained
(numpy / scipy / python-control only).

Conventions
-----------
* A system is a tuple ``(A, B, C, D)`` of real arrays, ``xdot = A x + B u``, ``y = C x + D u``, with
  ``A`` n x n, ``B`` n x m, ``C`` p x n, ``D`` p x m (``n = 0``, a static gain, is allowed: pass
  ``A = np.zeros((0, 0))``, ``B = np.zeros((0, m))``, ``C = np.zeros((p, 0))``).  Objects with ``.A .B .C .D``
  attributes (e.g. ``control.StateSpace``) are accepted too.  Both systems must have the same m and p;
  their state dimensions may differ.
* Plants may be unstable and may have poles on, or arbitrarily close to, the imaginary axis (s = 0
  included).  Nothing is evaluated at a pole: everything is done with the *normalised coprime factors*
  (graph symbols), which are stable.  The realisations must be stabilisable and detectable (true for any
  minimal realisation); if the Riccati equations fail, a minimal realisation (``control.minreal``) is tried.
* Graph symbols stack the input part first: the normalised right graph symbol is
  ``G = [M; N]`` ((m+p) x m, ``P = N M^-1``, ``G~G = I``) and the normalised left graph symbol is
  ``Gt = [-Nt, Mt]`` (p x (m+p), ``P = Mt^-1 Nt``, ``Gt Gt~ = I``), so that ``Gt G = 0``.  ``X~(s) = X(-s)^T``.

Definitions and methods
-----------------------
* nu-gap (Vinnicombe 1993; Vinnicombe 2001, ch. 3; Zhou & Doyle 1998, ch. 17)::

      delta_nu(P1, P2) = max_w kappa(P1(jw), P2(jw))   if det(I + P2~ P1)(jw) != 0 for all w and
                         wno det(I + P2~ P1) + eta(P1) - eta(P2) - eta_0(P2) = 0,
                       = 1                             otherwise,

  kappa = sigma_max((I + P2 P2^*)^-1/2 (P2 - P1) (I + P1^* P1)^-1/2) (chordal distance), eta = number of
  open-RHP poles, eta_0 = number of imaginary-axis poles, wno along the Nyquist contour indented into the
  RHP around imaginary-axis poles.  We use the equivalent graph-symbol form (the "standard treatment"
  of imaginary-axis poles -- no eps-shifted contour is needed):  kappa(jw) = sigma_max(Gt2(jw) G1(jw)),
  and the two conditions are  det(G2~ G1)(jw) != 0 for all w in [-inf, inf]  and  wno det(G2~ G1) = 0.
  (Equivalence: G2~ G1 = M2~ (I + P2~ P1) M1; with wno counted as RHP zeros minus RHP poles, det M1
  contributes eta(P1) (its zeros are the poles of P1, those on the axis being outside the indented
  contour) and det M2~ contributes -eta(P2) - eta_0(P2) (n2 - eta(P2) - eta_0(P2) zeros, n2 poles in
  the RHP), which is exactly the correction term above.)  Both symbols are continuous on the whole closed imaginary axis (w = 0 and w = inf included), whatever
  the poles of P1, P2 are.  The max is found on a dense log grid seeded with the poles' frequencies and
  then certified/refined with the Hamiltonian (Bruinsma-Steinbuch) iteration: the returned value is
  attained at some frequency and no frequency exceeds it by more than a relative 2e-9.  The winding number
  is counted exactly from eigenvalues (argument principle): det(G2~ G1) has exactly n2 poles in the open
  RHP (the mirrored poles of G2), hence wno = 0 iff it also has exactly n2 zeros there; its zeros are the
  eigenvalues of the "inverse" realisation A - B D^-1 C.  The zeros are bounded away from the axis
  unless kappa ~ 1; if one is numerically on the axis the result is 1 (conservative).
* gap metric (Zames & El-Sakkary 1980; Georgiou 1988; Georgiou & Smith 1990)::

      delta_g(P1, P2) = max(dg(P1, P2), dg(P2, P1)),   dg(P1, P2) = inf_{Q in Hinf} || G1 - G2 Q ||_inf.

  Georgiou's reduction: with the unitary U = [G2~; Gt2],  dg = inf_Q || [G2~ G1 - Q; Gt2 G1] ||_inf, a
  two-block Nehari problem.  For gamma > ||Gt2 G1||_inf take the spectral factor W (W, W^-1 in Hinf)
  with W~ W = gamma^2 I - (Gt2 G1)~ (Gt2 G1); then  dg <= gamma  iff  ||(G2~ G1 W^-1)_-||_H <= 1  (Hankel
  norm of the anti-stable part, Nehari's theorem; Francis 1987, "A course in Hinf control theory",
  two-block problem).  The smallest such gamma is found by bisection to an absolute tolerance of 1e-7
  (the returned value is the upper end of the final bracket; error budget 1e-6 absolute).

References: G. Vinnicombe, IEEE TAC 38(9):1371-1383, 1993; G. Vinnicombe, "Uncertainty and Feedback:
Hinf loop-shaping and the nu-gap metric", Imperial College Press, 2001; T.T. Georgiou, "On the computation
of the gap metric", Systems & Control Letters 11:253-257, 1988; T.T. Georgiou & M.C. Smith, IEEE TAC
35(6):673-686, 1990; K. Zhou & J.C. Doyle, "Essentials of Robust Control", 1998, ch. 16-17 (normalised
coprime factors, gap and nu-gap); D. McFarlane & K. Glover, LNCIS 138, 1990 (normalised coprime factor
formulas); N.A. Bruinsma & M. Steinbuch, Systems & Control Letters 14:287-293, 1990 (Hinf norm).
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

__all__ = ["gap_metrics", "nugap", "gap", "descriptor_to_ss"]

MAX_ENTRY = 1e150   # |entries| above this square to overflow: refused, not computed through infinities
GAP_TOL = 1e-7      # absolute bisection tolerance of the directed gaps
NUGAP_RTOL = 1e-9   # relative tolerance of the Hamiltonian certification of the nu-gap peak

_SS = tuple  # (A, B, C, D)


# ----------------------------------------------------------------------------------------------- input
def _as_ss(sys, name: str) -> _SS:
    if all(hasattr(sys, k) for k in "ABCD"):
        sys = (sys.A, sys.B, sys.C, sys.D)
    try:
        A, B, C, D = (np.asarray(x, dtype=float) for x in sys)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an (A, B, C, D) tuple of real arrays") from exc
    D = np.atleast_2d(D)
    if D.ndim != 2:
        raise ValueError(f"{name}: D must be 2-D, got shape {D.shape}")
    p, m = D.shape
    if A.size == 0:
        A, B, C = np.zeros((0, 0)), np.zeros((0, m)), np.zeros((p, 0))
    else:
        A, B, C = np.atleast_2d(A), np.atleast_2d(B), np.atleast_2d(C)
    n = A.shape[0]
    if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n):
        raise ValueError(f"{name}: inconsistent shapes A {A.shape}, B {B.shape}, C {C.shape}, D {D.shape}")
    if m == 0 or p == 0:
        raise ValueError(f"{name}: needs at least one input and one output")
    for x in (A, B, C, D):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name}: non-finite entries")
    big = max(float(np.max(np.abs(x), initial=0.0)) for x in (A, B, C, D))
    if big > MAX_ENTRY:
        raise ValueError(f"{name}: entries up to {big:.3g} are too large to compute with (limit {MAX_ENTRY:g}: "
                         "their squares overflow); rescale the model's units")
    return A, B, C, D


def _quiet(fn):
    """Run ``fn`` without numpy's floating-point warnings: a badly scaled model overflows inside the Riccati
    and Schur steps, which check their results for finiteness and answer with a ValueError (one line at the
    command line) -- the intermediate overflow warnings would only be noise in front of it."""
    @functools.wraps(fn)
    def quiet(*args, **kwargs):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kwargs)
    return quiet


def descriptor_to_ss(M, F, G) -> tuple:
    """``M xdot = F x + G u``, ``y = x``  ->  ``(A, B, C, D) = (M^-1 F, M^-1 G, I, 0)``.

    ``M`` must be square and well conditioned (``ValueError`` otherwise); uses a linear solve, not an
    explicit inverse.
    """
    M, F, G = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (M, F, G))
    n = M.shape[0]
    if M.shape != (n, n) or F.shape != (n, n) or G.ndim != 2 or G.shape[0] != n:
        raise ValueError(f"descriptor_to_ss: shapes M {M.shape}, F {F.shape}, G {G.shape} do not fit")
    if not (np.all(np.isfinite(M)) and np.all(np.isfinite(F)) and np.all(np.isfinite(G))):
        raise ValueError("descriptor_to_ss: non-finite entries")
    if np.linalg.cond(M) > 1e12:
        raise ValueError("descriptor_to_ss: M is singular or badly conditioned (cond > 1e12)")
    AB = np.linalg.solve(M, np.hstack([F, G]))
    return AB[:, :n].copy(), AB[:, n:].copy(), np.eye(n), np.zeros((n, G.shape[1]))


# ------------------------------------------------------------------------------------- small helpers
def _inv_sqrt_spd(R: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(R)
    return (V / np.sqrt(w)) @ V.T


def _care(A, B, Q, R, S):
    """Stabilising solution of A'X + XA - (XB + S) R^-1 (B'X + S') + Q = 0 and K = R^-1 (B'X + S'),
    with A - B K Hurwitz; None if there is none (numerically).

    R must be symmetric positive definite; Q may be indefinite.  Stable invariant subspace of the
    (balanced) Hamiltonian by an ordered real Schur form (Laub's method).  scipy's
    ``solve_continuous_are`` is avoided on purpose: it is several times slower for these small problems
    (its triangular solves are dominated by BLAS-threading overhead)."""
    n = A.shape[0]
    if n == 0:
        return np.zeros((0, 0)), np.zeros((B.shape[1], 0))
    RiS = np.linalg.solve(R, S.T)
    Ar = A - B @ RiS
    Z = np.block([[Ar, -B @ np.linalg.solve(R, B.T)], [-(Q - S @ RiS), -Ar.T]])
    if not np.all(np.isfinite(Z)):
        return None
    _, (scale, _) = sla.matrix_balance(Z, permute=False, separate=True)
    Zb = Z / scale[:, None] * scale[None, :]
    try:
        T, U, sdim = sla.schur(Zb, output="real", sort="lhp")
    except np.linalg.LinAlgError:     # the ordering failed (eigenvalues too close to the axis to sort)
        return None
    if sdim != n:
        return None
    ev = np.linalg.eigvals(T[:n, :n]) if n else np.zeros(0)
    if np.max(ev.real) >= -1e-13 * max(1.0, float(np.max(np.abs(ev)))):
        return None  # eigenvalues (numerically) on the imaginary axis: no stabilising solution
    U = U * scale[:, None]
    U11, U21 = U[:n, :n], U[n:, :n]
    try:
        X = np.linalg.solve(U11.T, U21.T).T
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(X)):
        return None
    X = 0.5 * (X + X.T)
    K = np.linalg.solve(R, B.T @ X + S.T)
    if np.max(np.linalg.eigvals(A - B @ K).real) >= 0.0:
        return None
    return X, K


def _series(first: _SS, second: _SS) -> _SS:
    """second * first (the output of ``first`` drives ``second``)."""
    A1, B1, C1, D1 = first
    A2, B2, C2, D2 = second
    n1, n2 = A1.shape[0], A2.shape[0]
    A = np.block([[A2, B2 @ C1], [np.zeros((n1, n2)), A1]])
    B = np.vstack([B2 @ D1, B1])
    C = np.hstack([C2, D2 @ C1])
    return A, B, C, D2 @ D1


def _freqresp(sys: _SS, w: np.ndarray) -> np.ndarray:
    """Frequency response at s = j w for every w (finite); shape (len(w), p, m); batched solves."""
    A, B, C, D = sys
    n = A.shape[0]
    w = np.asarray(w, dtype=float)
    if n == 0:
        return np.broadcast_to(D.astype(complex), (len(w), *D.shape)).copy()
    Mw = 1j * w[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(Mw, np.broadcast_to(B.astype(complex), (len(w), *B.shape)))
    return D[None] + C[None] @ X


def _sigma_max(sys: _SS, w: np.ndarray) -> np.ndarray:
    return np.linalg.svd(_freqresp(sys, w), compute_uv=False)[:, 0]


# --------------------------------------------------------------------------------- coprime factors
@dataclass
class _Factors:
    n: int
    right: _SS   # G = [M; N], stable, (m+p) x m, G~ G = I
    left: _SS    # Gt = [-Nt, Mt], stable, p x (m+p), Gt Gt~ = I


def _ncf(A, B, C, D) -> _Factors | None:
    """Normalised right and left coprime factorisations from the control / filter Riccati equations
    (McFarlane & Glover 1990; Zhou & Doyle 1998):
      X: A'X + XA - (XB + C'D) R^-1 (B'X + D'C) + C'C = 0,  R = I + D'D,  F = -R^-1 (B'X + D'C),
         [M; N] = [A + BF | B R^-1/2 ; F | R^-1/2 ; C + DF | D R^-1/2]
      Y: AY + YA' - (YC' + BD') Rt^-1 (CY + DB') + BB' = 0,  Rt = I + DD',  L = -(YC' + BD') Rt^-1,
         [-Nt, Mt] = [A + LC | -(B + LD), L ; Rt^-1/2 C | -Rt^-1/2 D, Rt^-1/2]."""
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    R = np.eye(m) + D.T @ D
    Rt = np.eye(p) + D @ D.T
    Rh, Rth = _inv_sqrt_spd(R), _inv_sqrt_spd(Rt)
    xr = _care(A, B, C.T @ C, R, C.T @ D)
    yr = _care(A.T, C.T, B @ B.T, Rt, B @ D.T)
    if xr is None or yr is None:
        return None
    F = -xr[1]                      # K = R^-1 (B'X + D'C) = -F
    L = -yr[1].T                    # dual: K = Rt^-1 (C Y + D B') = -L'
    right = (A + B @ F, B @ Rh, np.vstack([F, C + D @ F]), np.vstack([Rh, D @ Rh]))
    left = (A + L @ C, np.hstack([-(B + L @ D), L]), Rth @ C, Rth @ np.hstack([-D, np.eye(p)]))
    return _Factors(n, right, left)


def _factors(sys: _SS, name: str) -> _Factors:
    f = _ncf(*sys)
    if f is None:
        import control  # only needed for this fall-back

        try:
            red = control.minreal(control.ss(*sys), verbose=False)
            f = _ncf(*(np.asarray(x, dtype=float) for x in (red.A, red.B, red.C, red.D)))
        except Exception:  # any failure of the fall-back means "not stabilisable/detectable"
            f = None
        if f is None:
            raise ValueError(f"{name}: no normalised coprime factorisation -- the realisation is not "
                             "stabilisable/detectable (an uncontrollable or unobservable mode on or "
                             "right of the imaginary axis)")
    return f


def _conj(sys: _SS) -> _SS:
    """X~(s) = X(-s)^T."""
    A, B, C, D = sys
    return -A.T, -C.T, B.T, D.T


# ------------------------------------------------------------------------------------- Hinf norm
def _hamiltonian_freqs(sys: _SS, g: float) -> np.ndarray | None:
    """Frequencies w >= 0 where g may be a singular value of sys(jw): the (numerically) imaginary
    eigenvalues of the Hamiltonian; None if g <= sigma_max(D) (then g is exceeded at w = inf)."""
    A, B, C, D = sys
    m, p = B.shape[1], C.shape[0]
    Rg = g * g * np.eye(m) - D.T @ D
    if np.min(np.linalg.eigvalsh(Rg)) <= 0.0:
        return None
    RiDC = np.linalg.solve(Rg, D.T @ C)
    Ah = A + B @ RiDC
    H = np.block([[Ah, B @ np.linalg.solve(Rg, B.T)],
                  [-C.T @ (np.eye(p) + D @ np.linalg.solve(Rg, D.T)) @ C, -Ah.T]])
    lam = np.linalg.eigvals(H)
    # generous threshold: a false candidate only costs an evaluation, a missed one could miss the peak
    on_axis = np.abs(lam.real) <= 1e-6 * np.maximum(1.0, np.abs(lam))
    return np.unique(np.abs(lam[on_axis].imag))


def _default_grid(sys: _SS) -> np.ndarray:
    lam = np.linalg.eigvals(sys[0]) if sys[0].shape[0] else np.zeros(0)
    mags = np.abs(lam)
    mags = mags[mags > 0]
    lo = 0.01 * mags.min() if mags.size else 1e-3
    hi = 100.0 * mags.max() if mags.size else 1e3
    lo, hi = max(lo, 1e-12), max(hi, 10 * lo)
    npts = int(min(1200, max(200, 30 * np.log10(hi / lo))))
    extra = np.concatenate([[0.0], np.abs(lam.imag), mags])
    return np.unique(np.concatenate([np.geomspace(lo, hi, npts), extra]))


def _peak_gain(sys: _SS, freqs=None) -> float:
    """sup over w of sigma_max(sys(jw)) for a system with no imaginary-axis poles.

    freqs=None: dense grid + Bruinsma-Steinbuch Hamiltonian refinement (certified to NUGAP_RTOL);
    otherwise the max over the given frequencies only."""
    A, B, C, D = sys
    d_inf = np.linalg.norm(D, 2) if D.size else 0.0
    if freqs is not None:
        w = np.abs(np.asarray(freqs, dtype=float).ravel())
        if w.size == 0 or not np.all(np.isfinite(w)):
            raise ValueError("freqs must be a non-empty array of finite frequencies (rad/s)")
        return float(np.max(_sigma_max(sys, w)))
    if A.shape[0] == 0:
        return float(d_inf)
    w = _default_grid(sys)
    vals = _sigma_max(sys, w)
    k = int(np.argmax(vals))
    lb = max(float(vals[k]), d_inf)
    for _ in range(60):
        g = lb * (1.0 + 2.0 * NUGAP_RTOL) + 1e-300
        if g <= d_inf:
            break
        ws = _hamiltonian_freqs(sys, g)
        if ws is None or ws.size == 0:
            break
        ws = np.concatenate([[0.0], ws])
        cand = np.unique(np.concatenate([ws, 0.5 * (ws[1:] + ws[:-1])]))
        v = _sigma_max(sys, cand)
        j = int(np.argmax(v))
        if v[j] <= lb * (1.0 + NUGAP_RTOL):
            break  # the candidates were spurious (eigenvalues near, not on, the axis)
        lb = float(v[j])
    return lb


# ------------------------------------------------------------------------------------------- nu-gap
def _winding_ok(f1: _Factors, f2: _Factors) -> bool:
    """wno det(G2~ G1) == 0 (with det != 0 on the axis), counted by the argument principle."""
    R = _series(f1.right, _conj(f2.right))           # G2~ G1, m x m: n2 poles in the RHP, n1 in the LHP
    A, B, C, D = R
    if A.shape[0] == 0:
        return True
    if np.linalg.cond(D) > 1e10:
        return False                                 # kappa(inf) = 1
    Ax = A - B @ np.linalg.solve(D, C)
    zeros = np.linalg.eigvals(Ax)
    if np.any(np.abs(zeros.real) <= 1e3 * np.finfo(float).eps * max(1.0, np.linalg.norm(Ax, 1))):
        return False   # a zero (numerically) on the axis: det(G2~ G1)(jw) = 0, i.e. kappa(jw) = 1
    return int(np.sum(zeros.real > 0)) == f2.n


def _nugap_f(f1: _Factors, f2: _Factors, freqs=None) -> float:
    S = _series(f1.right, f2.left)                  # Gt2 G1: kappa(jw) = sigma_max(S(jw))
    k = _peak_gain(S, freqs)
    if k >= 1.0 - 1e-12 or not _winding_ok(f1, f2):
        return 1.0
    return float(min(max(k, 0.0), 1.0))


# ---------------------------------------------------------------------------------------------- gap
def _directed_gap(f1: _Factors, f2: _Factors, norm_s: float) -> float:
    """dg(P1, P2) = inf_Q ||G1 - G2 Q||_inf by Georgiou's two-block reduction and bisection."""
    S = _series(f1.right, f2.left)                  # Gt2 G1 (stable, p x m)
    As, Bs, Cs, Ds = S
    m = Bs.shape[1]
    A2g, B2g, C2g, D2g = f2.right
    A1g, B1g, C1g, D1g = f1.right
    n2 = A2g.shape[0]
    if n2 == 0:
        # G2 is constant: G2~ G1 is stable, the Q = G2~ G1 choice reaches the lower bound ||S||
        return float(min(norm_s, 1.0))
    # anti-stable part R_- of R = G2~ G1:  (Aa, Ba, B2g', 0) with Aa = -A2g'
    Aa, Bx = -A2g.T, -C2g.T
    if A1g.shape[0]:
        T = sla.solve_sylvester(Aa, -A1g, Bx @ C1g)   # Aa T - T A1g = Bx C1g
        Ba = Bx @ D1g + T @ B1g
    else:
        Ba = Bx @ D1g
    # Hankel singular values of an anti-stable (Aa, B', B2g', 0): gramians of the mirrored stable
    # system (A2g', B', -B2g'); its observability gramian Lo does not depend on B'
    Lo = sla.solve_continuous_lyapunov(A2g, -(B2g @ B2g.T))  # A2g Lo + Lo A2g' + B2g B2g' = 0
    lw, lv = np.linalg.eigh(0.5 * (Lo + Lo.T))
    Lo_h = (lv * np.sqrt(np.clip(lw, 0.0, None))) @ lv.T

    def hankel_sv(Bp: np.ndarray) -> np.ndarray:
        Lc = sla.solve_continuous_lyapunov(A2g.T, -(Bp @ Bp.T))
        M = Lo_h @ (0.5 * (Lc + Lc.T)) @ Lo_h
        return np.sqrt(np.clip(np.linalg.eigvalsh(0.5 * (M + M.T)), 0.0, None))

    def hankel(Bp: np.ndarray) -> float:
        return float(np.max(hankel_sv(Bp)))

    def feasible(g: float) -> bool:
        # spectral factor of I - (S/g)~(S/g) = (W/g)~ (W/g); Popov-form Riccati equation
        Ct, Dt = Cs / g, Ds / g
        Rg = np.eye(m) - Dt.T @ Dt
        if np.min(np.linalg.eigvalsh(Rg)) <= 0.0:
            return False
        sol = _care(As, Bs, -Ct.T @ Ct, Rg, -Ct.T @ Dt)
        if sol is None:
            return False
        K = sol[1]
        Rgh = _inv_sqrt_spd(Rg)
        Aw, Bw, Cw, Dw = As - Bs @ K, Bs @ Rgh, -K, Rgh           # (W/g)^-1
        Tw = sla.solve_sylvester(Aa, -Aw, Ba @ Cw)               # anti-stable part of R_- (W/g)^-1
        Bp = Ba @ Dw + Tw @ Bw
        if not np.all(np.isfinite(Bp)):
            return False
        # ||(R W^-1)_-||_H < 1  <=>  ||(R_- (W/g)^-1)_-||_H < g
        return hankel(Bp) < g

    sv = hankel_sv(Ba)
    lb = max(norm_s, float(np.max(sv)))
    if lb >= 1.0 - GAP_TOL:
        return 1.0
    # upper bound from Q = stable part of G2~ G1:  ||[R_-; S]|| <= sqrt(||R_-||^2 + ||S||^2), and
    # ||R_-||_inf <= 2 * (sum of its Hankel singular values)
    hi = min(1.0, float(np.hypot(2.0 * np.sum(sv), norm_s)) * (1.0 + 1e-12))
    g0 = lb + max(1e-9, 1e-9 * lb)
    if g0 >= hi or feasible(g0):
        return float(min(g0, hi))
    lo = g0
    while hi - lo > GAP_TOL:
        mid = 0.5 * (lo + hi)
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return float(hi)


# ------------------------------------------------------------------------------------------- public
def _prepare(sys1, sys2):
    s1, s2 = _as_ss(sys1, "sys1"), _as_ss(sys2, "sys2")
    if s1[3].shape != s2[3].shape:
        raise ValueError(f"sys1 is {s1[3].shape[0]}x{s1[3].shape[1]} (outputs x inputs) but sys2 is "
                         f"{s2[3].shape[0]}x{s2[3].shape[1]}")
    return _factors(s1, "sys1"), _factors(s2, "sys2")


def _gap_f(f1: _Factors, f2: _Factors) -> float:
    n12 = _peak_gain(_series(f1.right, f2.left))     # = sup kappa, computed from both sides
    n21 = _peak_gain(_series(f2.right, f1.left))
    # the pointwise chordal distance is symmetric, so n12 == n21 up to round-off; use the larger
    ns = max(n12, n21)
    return float(min(max(_directed_gap(f1, f2, ns), _directed_gap(f2, f1, ns)), 1.0))


@_quiet
def gap_metrics(sys1, sys2, *, freqs=None) -> tuple[float, float]:
    """Return (gap, nugap) between two LTI systems with the same numbers of inputs and outputs.

    sys1/sys2 are (A, B, C, D) tuples of numpy arrays (continuous time), possibly unstable, possibly
    with imaginary-axis poles (see the module docstring for conventions and methods).  Both values are in
    [0, 1], symmetric, 0 for identical transfer functions, and nugap <= gap.

    gap:   Georgiou/Zames gap delta_g = max of the two directed gaps, bisection to 1e-7 absolute
           (result is an upper bound within 1e-6 of the exact value).
    nugap: Vinnicombe nu-gap; with ``freqs=None`` the supremum over all frequencies (grid +
           Hamiltonian certification, relative accuracy ~1e-9); with ``freqs`` (rad/s) the max of the
           chordal distance over those frequencies only (the winding condition is still checked exactly).
    """
    f1, f2 = _prepare(sys1, sys2)
    nu = _nugap_f(f1, f2, freqs)
    return _gap_f(f1, f2), nu


@_quiet
def nugap(sys1, sys2, *, freqs=None) -> float:
    """Vinnicombe nu-gap between sys1 and sys2 (see :func:`gap_metrics`)."""
    f1, f2 = _prepare(sys1, sys2)
    return _nugap_f(f1, f2, freqs)


@_quiet
def gap(sys1, sys2) -> float:
    """Gap metric between sys1 and sys2 (see :func:`gap_metrics`); absolute accuracy 1e-6."""
    f1, f2 = _prepare(sys1, sys2)
    return _gap_f(f1, f2)
