"""Classical and disk-based stability margins of loop transfer functions (python-control 0.10.2).

Conventions
-----------
* ``L`` is the loop transfer function of the negative-feedback loop ``feedback(L, I)``,
  broken where the margin is wanted: ``K*P`` at the plant input, ``P*K`` at the output.
* Frequencies are rad/s. Values with ``_db`` / ``_deg`` in their key are in dB / degrees;
  everything else is SI / dimensionless.
* "Not defined" is ``math.inf`` for a margin (e.g. no phase crossover -> infinite gain
  margin) and ``math.nan`` for the frequency at which it occurs. :func:`json_safe`
  maps ``inf`` to ``"inf"`` and ``nan`` to ``None``.
* Disk margins are only meaningful for a nominally stable closed loop, but
  ``control.disk_margins`` does not check that. Here the closed loop is checked first;
  if it is unstable, the disk margin, disk gain margin (dB) and disk phase margin are 0.
* Skew ``sigma`` (default 0, balanced): the disk ``alpha`` is ``1/max_w mu(S + (sigma-1)/2 I)``.
  For sigma = 0 the guaranteed gain range is ``[(2-alpha)/(2+alpha), (2+alpha)/(2-alpha)]``
  and the phase margin ``2*atan(alpha/2)``, simultaneously in all channels (MIMO: each
  channel independently, complex-diagonal perturbation at the loop-break point).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import control
import numpy as np

__all__ = [
    "bode_data",
    "default_omega",
    "disk_margin_to_gain_phase",
    "json_safe",
    "loop_margins",
    "multiloop_disk_margins",
    "nichols_plot",
]

_REFINE_POINTS = 64
_REFINE_PASSES = 3


# ------------------------------------------------------------------------------- helpers


def json_safe(obj):
    """Recursively convert to JSON-safe Python: inf -> "inf"/"-inf", nan -> None, numpy -> builtin."""
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [json_safe(v) for v in obj.tolist()]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        if math.isinf(obj):
            return "inf" if obj > 0 else "-inf"
    return obj


def _check_lti(L) -> None:
    if not isinstance(L, (control.TransferFunction, control.StateSpace)):
        raise TypeError(f"expected a control.TransferFunction or control.StateSpace, got {type(L).__name__}")
    if L.ninputs != L.noutputs:
        raise ValueError(f"loop transfer function must be square, got {L.noutputs}x{L.ninputs}")


def _is_discrete(L) -> bool:
    return bool(L.isdtime(strict=True))


def _nyquist(L) -> float:
    return math.pi / float(L.dt)


def _closed_loop_poles(L) -> np.ndarray:
    n = L.ninputs
    eye = np.eye(n) if n > 1 else 1.0
    try:
        cl = control.feedback(control.ss(L), eye)
    except (ValueError, TypeError, ArithmeticError):  # e.g. improper TF (PID with tau_d = 0)
        cl = control.feedback(L, eye)
    return np.atleast_1d(cl.poles())


def _closed_loop_stable(L) -> bool:
    p = _closed_loop_poles(L)
    if p.size == 0:
        return True
    if _is_discrete(L):
        return bool(np.all(np.abs(p) < 1.0 - 1e-12))
    return bool(np.all(p.real < -1e-12 * max(1.0, float(np.max(np.abs(p))))))


def _characteristic_freqs(L) -> np.ndarray:
    """|s| of open- and closed-loop poles and zeros (rad/s), nonzero and finite."""
    roots = [np.atleast_1d(L.poles())]
    try:
        roots.append(np.atleast_1d(L.zeros()))
    except Exception:  # noqa: BLE001 - zeros of odd MIMO realisations may fail; poles suffice
        pass
    try:
        roots.append(_closed_loop_poles(L))
    except Exception:  # noqa: BLE001
        pass
    r = np.concatenate(roots) if roots else np.array([])
    r = r[np.isfinite(r)]
    if _is_discrete(L):
        r = r[np.abs(r) > 0]
        r = np.log(r.astype(complex)) / float(L.dt)
    w = np.abs(r)
    return w[(w > 1e-12) & np.isfinite(w)]


def default_omega(L, points_per_decade: int = 40) -> np.ndarray:
    """Log-spaced grid (rad/s, > 0) covering three decades either side of L's dynamics.

    Spans the open-loop poles/zeros and closed-loop poles; capped just below the Nyquist
    frequency for discrete-time systems.
    """
    _check_lti(L)
    w = _characteristic_freqs(L)
    lo = float(np.min(w)) * 1e-3 if w.size else 1e-3
    hi = float(np.max(w)) * 1e3 if w.size else 1e3
    lo, hi = min(lo, 1e-2), max(hi, 1e2)
    if _is_discrete(L):
        hi = min(hi, _nyquist(L) * (1.0 - 1e-9))
        lo = min(lo, hi * 1e-4)
    n = max(int(math.ceil(points_per_decade * math.log10(hi / lo))), 50)
    return np.logspace(math.log10(lo), math.log10(hi), n)


def bode_data(L, omega) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude (absolute, not dB) and phase (rad, unwrapped along omega) of L(jw).

    SISO: two 1-D arrays of len(omega). MIMO: arrays of shape (noutputs, ninputs, len(omega)).
    """
    if not isinstance(L, control.LTI):
        raise TypeError("L must be a python-control LTI system")
    omega = np.asarray(omega, dtype=float)
    h = np.asarray(L.frequency_response(omega, squeeze=False).frdata)  # (p, m, n), complex
    mag = np.abs(h)
    phase = np.unwrap(np.angle(h), axis=-1)
    if L.issiso():
        return mag[0, 0], phase[0, 0]
    return mag, phase


def mu_upper_bound(M: np.ndarray) -> float:
    """Upper bound of the structured singular value of M for n complex scalar blocks.

    mu(M) <= min_D sigma_max(D M D^-1) over positive diagonal D (Doyle), exact for n <= 3.  This is the
    bound SLICOT's ab13md computes; we compute it here because slycot 0.7.1's ab13md never returns for
    some 4x4 matrices of our helicopter loops (seen at w = 1 rad/s).  D starts from Osborne balancing of
    |M| and is refined by Nelder-Mead on log D (the problem is convex in log D).
    """
    M = np.asarray(M, dtype=complex)
    n = M.shape[0]
    if n == 1:
        return float(abs(M[0, 0]))
    A = np.abs(M) + 1e-300
    d = np.ones(n)
    for _ in range(30):  # Osborne: equalise row and column norms of D |M| D^-1
        for i in range(n):
            r = np.sum(A[i, :] / d) * d[i] - A[i, i]
            c = np.sum(A[:, i] * d) / d[i] - A[i, i]
            if r > 0 and c > 0:
                d[i] *= math.sqrt(c / r)
        d /= d[-1]
        d = np.clip(d, 1e-12, 1e12)

    def smax(x):
        e = np.exp(np.clip(np.append(x, 0.0), -40.0, 40.0))
        return float(np.linalg.norm((e[:, None] * M) / e[None, :], 2))

    from scipy.optimize import minimize

    x0 = np.log(d[:-1])
    res = minimize(smax, x0, method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-10, "maxiter": 2000})
    return min(float(res.fun), smax(x0), float(np.linalg.norm(M, 2)))


def _alpha_curve(L, w: np.ndarray, skew: float) -> np.ndarray:
    """Disk margin alpha(w) = 1 / mu(S + (skew - 1)/2 I) on a frequency grid."""
    if L.issiso():
        return np.asarray(control.disk_margins(L, w, skew=skew, returnall=True)[0], dtype=float)
    # an integrator makes L(0) infinite while S(0) is finite: evaluate w = 0 just off the origin
    we = np.maximum(np.asarray(w, dtype=float), 1e-9)
    with np.errstate(all="ignore"):
        h = np.asarray(L.frequency_response(we, squeeze=False).frdata)  # (p, m, n)
        bad = ~np.all(np.isfinite(h), axis=(0, 1))
        if bad.any():  # a loop pole exactly on the grid (e.g. an undamped mode): step just off it
            h[:, :, bad] = np.asarray(L.frequency_response(we[bad] * (1 + 1e-7), squeeze=False).frdata)
    n = h.shape[0]
    I = np.eye(n)
    out = np.empty(len(w))
    for k in range(len(w)):
        S = np.linalg.inv(I + h[:, :, k])
        mu = mu_upper_bound(S + 0.5 * (skew - 1.0) * I)
        out[k] = 1.0 / mu if mu > 0 else math.inf
    return out


def _disk_scan(L, omega, skew: float) -> dict:
    """Worst-case disk margin over omega with local refinement around the minimum."""
    w = np.asarray(omega, dtype=float)
    dm = _alpha_curve(L, w, skew)
    i = int(np.argmin(dm))
    best = (float(dm[i]), float(w[i]))
    grid = w
    for _ in range(_REFINE_PASSES):
        lo = grid[max(i - 1, 0)]
        hi = grid[min(i + 1, len(grid) - 1)]
        if not hi > lo:
            break
        grid = np.linspace(lo, hi, _REFINE_POINTS)
        dm_r = _alpha_curve(L, grid, skew)
        i = int(np.argmin(dm_r))
        if dm_r[i] < best[0]:
            best = (float(dm_r[i]), float(grid[i]))
    alpha, w_at = best[0], best[1]
    # control.disk_margins returns alpha = 2 - 1e-15 for L = k/s (|S - T| = 1 at every w),
    # which turns an infinite disk gain margin into ~300 dB: snap alpha onto the thresholds
    # where the disk reaches the origin / infinity (2/(1 - skew), 2/(1 + skew)).
    for thr in (
        2.0 / (1.0 - skew) if skew < 1.0 else math.inf,
        2.0 / (1.0 + skew) if skew > -1.0 else math.inf,
    ):
        if math.isfinite(thr) and abs(alpha - thr) <= 1e-9 * thr:
            alpha = thr
    return {"disk_margin": alpha, "disk_margin_rad_s": w_at, **disk_margin_to_gain_phase(alpha, skew)}


def disk_margin_to_gain_phase(alpha: float, skew: float = 0.0) -> dict:
    """Disk alpha -> gain range (absolute factors), disk gain margin (dB), phase margin (deg).

    Same formulas as control.disk_margins. For skew 0:
    gain range [(2-alpha)/(2+alpha), (2+alpha)/(2-alpha)], DGM = 20 log10((2+alpha)/(2-alpha)),
    DPM = 2 atan(alpha/2) (90 deg at alpha = 2, where the disk is the right half-plane).
    """
    a = np.float64(alpha)
    if not a > 0.0:
        return {"disk_gain_margin_db": 0.0, "disk_phase_margin_deg": 0.0, "disk_gain_range": (1.0, 1.0)}
    with np.errstate(divide="ignore", invalid="ignore"):
        gmin = (1 - 0.5 * a * (1 - skew)) / (1 + 0.5 * a * (1 + skew))
        gmax = (1 + 0.5 * a * (1 - skew)) / (1 - 0.5 * a * (1 + skew))
        dgm = 20.0 * np.log10(np.minimum(1.0 / gmin, gmax))
        if np.isnan(dgm):
            dgm = np.inf
        if np.isinf(gmax):
            dpm = 90.0
        else:
            c = (1 + gmin * gmax) / (gmin + gmax)
            dpm = math.inf if abs(c) >= 1.0 else math.degrees(math.acos(c))
    if not gmax > 0.0:  # disk reaches past infinity: unbounded gain increase
        gmax = np.inf
    return {
        "disk_gain_margin_db": float(dgm),
        "disk_phase_margin_deg": float(dpm),
        "disk_gain_range": (max(float(gmin), 0.0), float(gmax)),
    }


_UNSTABLE_DISK = {
    "disk_margin": 0.0,
    "disk_margin_rad_s": math.nan,
    "disk_gain_margin_db": 0.0,
    "disk_phase_margin_deg": 0.0,
    "disk_gain_range": (1.0, 1.0),
}


def _disk_grid(L, omega) -> np.ndarray:
    w = default_omega(L) if omega is None else np.asarray(omega, dtype=float)
    if w.ndim != 1 or w.size == 0 or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("omega must be a non-empty 1-D array of non-negative finite frequencies")
    if _is_discrete(L) and np.any(w >= _nyquist(L)):
        raise ValueError("omega must stay below the Nyquist frequency pi/dt")
    if omega is None:
        w = np.concatenate([[0.0], w])  # S is finite at w = 0 for a stable closed loop
    return np.unique(w)


# ------------------------------------------------------------------------------- SISO


def loop_margins(L, omega=None, skew: float = 0.0) -> dict:
    """Classical and disk margins of a SISO loop transfer function L (negative feedback).

    Returns a dict with
      ``crossover_rad_s`` (gain crossover, |L| = 1), ``phase_margin_deg``,
      ``phase_crossover_rad_s`` (phase = -180 deg), ``gain_margin_db`` (the crossing
      closest to 0 dB, as control.stability_margins picks it; negative = gain-reduction
      margin; ``inf`` if the phase never crosses -180 deg),
      ``stability_margin`` (min |1 + L|) and ``stability_margin_rad_s``,
      ``disk_margin`` (alpha), ``disk_margin_rad_s``, ``disk_gain_margin_db``,
      ``disk_phase_margin_deg``, ``disk_gain_range`` (absolute gain factors),
      ``closed_loop_stable`` and ``skew``.
    The disk margin is evaluated on ``omega`` (default :func:`default_omega` plus w = 0)
    and refined locally around the worst frequency.
    """
    _check_lti(L)
    if not L.issiso():
        raise ValueError("loop_margins needs a SISO loop; use multiloop_disk_margins for MIMO")
    if _is_discrete(L):
        # control.stability_margins' polynomial method is unreliable for fast-sampled loops
        # (500 Hz: PM of -14 deg instead of +18 deg on a textbook loop); 'best' notices and
        # warns. Use its interpolating FRD method on our own grid directly.
        wf = default_omega(L) if omega is None else np.asarray(omega, dtype=float)
        data = control.FrequencyResponseData(L, wf[wf > 0], smooth=True)
    else:
        data = L
    gm, pm, sm, wpc, wgc, wms = (float(v) for v in control.stability_margins(data))
    stable = _closed_loop_stable(L)
    out = {
        "crossover_rad_s": wgc,
        "phase_margin_deg": pm,
        "phase_crossover_rad_s": wpc,
        "gain_margin_db": math.inf if math.isinf(gm) else (20.0 * math.log10(gm) if gm > 0 else -math.inf),
        "stability_margin": sm,
        "stability_margin_rad_s": wms,
        "closed_loop_stable": stable,
        "skew": float(skew),
    }
    # control.stability_margins only looks at stationary points of |1 + L|, so it returns
    # inf when the infimum is approached asymptotically (L = k/s: min |1 + L| -> 1 as
    # w -> inf). Take the smaller of that and a grid search.
    wg = default_omega(L) if omega is None else np.asarray(omega, dtype=float)
    wg = wg[wg > 0]
    dist = np.abs(1.0 + np.asarray(L.frequency_response(wg).frdata).reshape(-1))
    j = int(np.argmin(dist))
    if dist[j] < sm:
        out["stability_margin"], out["stability_margin_rad_s"] = float(dist[j]), float(wg[j])
    if stable:
        out.update(_disk_scan(L, _disk_grid(L, omega), skew))
    else:
        out.update(_UNSTABLE_DISK)
    return out


# ------------------------------------------------------------------------------- MIMO


def _loop_at_a_time(L, i: int):
    """SISO loop seen when channel i is broken and all other channels stay closed."""
    n = L.ninputs
    d = np.eye(n)
    d[i, i] = 0.0
    closed_others = control.feedback(control.ss(L), d)
    li = closed_others[i, i]
    return control.minreal(li, verbose=False)


def multiloop_disk_margins(L, omega=None, skew: float = 0.0) -> dict:
    """Multiloop disk margin of a square MIMO loop (all channels perturbed simultaneously
    and independently), from our own D-scaled upper bound of mu (``mu_upper_bound``: the bound SLICOT's
    ab13md computes, which slycot 0.7.1 does not return for some of our 4x4 loops; ``control.disk_margins``
    is used only for SISO loops).

    Pass L = K*P for margins at the plant input (P*K for the output). Returns
    ``disk_margin`` (alpha), ``disk_margin_rad_s``, ``disk_gain_margin_db``,
    ``disk_phase_margin_deg``, ``disk_gain_range``, ``closed_loop_stable``, ``skew`` and
    ``loop_at_a_time``: for each channel, :func:`loop_margins` of the SISO loop broken at
    that channel with the other loops closed (classical and disk margins).
    Since mu is bounded from above, alpha is a guaranteed (possibly slightly conservative)
    value; for up to three complex scalar blocks the bound is exact.
    """
    _check_lti(L)
    stable = _closed_loop_stable(L)
    out: dict = {"closed_loop_stable": stable, "skew": float(skew)}
    if stable:
        out.update(_disk_scan(L, _disk_grid(L, omega), skew))
    else:
        out.update(_UNSTABLE_DISK)
    if L.issiso():
        out["loop_at_a_time"] = [loop_margins(L, omega, skew)]
    else:
        out["loop_at_a_time"] = [loop_margins(_loop_at_a_time(L, i), omega, skew) for i in range(L.ninputs)]
    return out


# ------------------------------------------------------------------------------- plotting


def _fmt(x: float, unit: str, nd: int = 1) -> str:
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    if math.isnan(x):
        return "n/a"
    return f"{x:.{nd}f}{unit}"


def _interp_log(w_target: float, w: np.ndarray, y: np.ndarray) -> float:
    return float(np.interp(math.log(w_target), np.log(w), y))


def nichols_plot(loops: Mapping[str, object], path, omega=None, title: str | None = None) -> Path:
    """Write a Nichols chart (PNG, Agg) of each SISO loop with margin points marked.

    Marks: circle at the gain crossover (0 dB, phase-margin bar to -180 deg), square at the
    phase crossover (-180 deg, gain-margin bar to 0 dB), '+' at the critical point. The
    legend and title give GM / PM and the disk margins of each loop. Returns the path.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if not loops:
        raise ValueError("no loops to plot")
    path = Path(path)
    fig = Figure(figsize=(9.0, 7.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    title_lines = [title or "Nichols chart"]
    ymin, ymax = -20.0, 20.0
    for name, L in loops.items():
        m = loop_margins(L, omega)
        w = default_omega(L) if omega is None else np.asarray(omega, dtype=float)
        w = w[w > 0]
        mag, ph = bode_data(L, w)
        with np.errstate(divide="ignore"):
            db = 20.0 * np.log10(mag)
        deg = np.degrees(ph)
        # place the curve so the crossover (or the lowest frequency) lies in (-360, 0]
        ref_w = m["crossover_rad_s"] if math.isfinite(m["crossover_rad_s"]) else w[0]
        ref = _interp_log(ref_w, w, deg)
        deg = deg - 360.0 * math.ceil(ref / 360.0)
        keep = np.isfinite(db) & (db > -80.0) & (db < 80.0)
        label = (
            f"{name}: GM {_fmt(m['gain_margin_db'], ' dB')}, PM {_fmt(m['phase_margin_deg'], ' deg')}, "
            f"disk {_fmt(m['disk_gain_margin_db'], ' dB', 2)} / {_fmt(m['disk_phase_margin_deg'], ' deg')}"
        )
        (line,) = ax.plot(deg[keep], db[keep], label=label, lw=1.6)
        color = line.get_color()
        if keep.any():
            ymin, ymax = min(ymin, float(db[keep].min())), max(ymax, float(db[keep].max()))
        wgc = m["crossover_rad_s"]
        if math.isfinite(wgc) and w[0] <= wgc <= w[-1]:
            p = _interp_log(wgc, w, deg)
            crit = p - m["phase_margin_deg"] if math.isfinite(m["phase_margin_deg"]) else p
            ax.plot([p], [0.0], "o", color=color, ms=7)
            ax.plot([crit, p], [0.0, 0.0], "-", color=color, lw=3, alpha=0.5)
        wpc = m["phase_crossover_rad_s"]
        if math.isfinite(wpc) and w[0] <= wpc <= w[-1]:
            p = _interp_log(wpc, w, deg)
            g = _interp_log(wpc, w, db)
            ax.plot([p], [g], "s", color=color, ms=7)
            ax.plot([p, p], [g, 0.0], "-", color=color, lw=3, alpha=0.5)
        stab = "" if m["closed_loop_stable"] else " UNSTABLE"
        title_lines.append(
            f"{name}{stab}: GM {_fmt(m['gain_margin_db'], ' dB')} @ {_fmt(m['phase_crossover_rad_s'], ' rad/s', 2)}, "
            f"PM {_fmt(m['phase_margin_deg'], ' deg')} @ {_fmt(m['crossover_rad_s'], ' rad/s', 2)}, "
            f"disk alpha {m['disk_margin']:.3f} (+/-{_fmt(m['disk_gain_margin_db'], ' dB', 2)}, "
            f"+/-{_fmt(m['disk_phase_margin_deg'], ' deg')})"
        )
    control.nichols_grid(ax=ax)
    lo_ph, hi_ph = ax.get_xlim()
    for c in np.arange(-180.0 + 360.0 * math.floor((lo_ph + 180.0) / 360.0), hi_ph + 1.0, 360.0):
        ax.plot([c], [0.0], "r+", ms=12, mew=2)
    ax.set_ylim(max(ymin, -60.0) - 5.0, min(ymax, 60.0) + 5.0)
    ax.set_xlabel("open-loop phase (deg)")
    ax.set_ylabel("open-loop gain (dB)")
    ax.set_title("\n".join(title_lines), fontsize=8)
    ax.legend(loc="lower right", fontsize=7)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=110)
    return path
