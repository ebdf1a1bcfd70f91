"""Wind: steady wind + discrete gust + seeded Dryden turbulence, as a pure function of (t, position).

Frames and units: the world frame is NED (north, east, down) with its origin at home on the ground;
``t`` is simulation time in s, positions are NED in m, and every velocity is the NED velocity of the
*air* in m/s (a wind "toward north" has a positive north component).  Angles are radians.

Purity: every component draws all its random numbers once, at construction, from
``numpy.random.default_rng(seed)``; evaluation has no state.  ``velocity(t, pos)`` therefore returns
the same value whatever was evaluated before, in any order, and the same seed reproduces the same
field bit for bit.

Evaluation is compiled: ``WindField.packed()`` lays the field out as one float64 array (``pack layout``
below) and ``wind_kernel`` evaluates it; ``WindField.velocity`` and the plant side's physics kernel
(``sitl.runner``) call the same code, so the wind logged, sensed and flown are one function.  The
turbulence sum runs harmonic by harmonic in a fixed order (it was two BLAS matrix-vector products,
whose summation order depends on the BLAS build and the CPU), the same bits on every machine.

Turbulence model (``DrydenTurbulence``)
---------------------------------------
Dryden spectra (MIL-F-8785C / MIL-HDBK-1797 form), one-sided, in spatial frequency Omega (rad/m)::

    Phi_u(Omega) = sigma_h^2 (2 L_h / pi) / (1 + (L_h Omega)^2)                      longitudinal
    Phi_v(Omega) = sigma_h^2 (L_h / pi) (1 + 3 (L_h Omega)^2) / (1 + (L_h Omega)^2)^2  lateral
    Phi_w(Omega) = sigma_v^2 (L_v / pi) (1 + 3 (L_v Omega)^2) / (1 + (L_v Omega)^2)^2  vertical

Each integrates to sigma^2 over 0 < Omega < inf.  A point passed by the frozen field at speed V sees
the temporal spectrum Phi(omega) = Phi(omega / V) / V, omega = V Omega (rad/s).

Realisation (spectral representation, Shinozuka & Deodatis 1991): per axis a sum of ``n_harmonics``
cosines with independent uniform random phases.  The dimensionless wavenumber x = L Omega is split
into ``n_harmonics`` log-uniform bins between ``x_min`` and ``x_max``; the first bin is extended down
to 0 and the last up to infinity.  Each harmonic carries *exactly* the Dryden variance of its bin
(from the analytic cumulative spectrum), so the variance of every axis is exactly sigma^2 and the
line density follows the spectrum; its wavenumber is drawn log-uniformly inside its bin (frequency
jitter: no common period, no spurious periodicity).  x_max corresponds to ``max_frequency`` (default
25 Hz) at the convection speed: far above the vehicle's bandwidth, far below the 500 Hz Nyquist
frequency of the 1 kHz physics step (the Dryden variance above 25 Hz is below 0.3 % at the defaults).
Defaults: 128 harmonics per axis, x_min = 0.01 (the first bin, which absorbs the variance below,
holds 0.6 % of the longitudinal variance).

Space-time structure (Taylor's frozen-turbulence hypothesis): the field is a frozen pattern swept at
the convection velocity c = ``mean_speed`` * (cos ``direction``, sin ``direction``, 0)::

    u(t, x) = f(x - c t),   f(xi) = sum_k a_k cos(kappa_k . xi + phi_k)

Harmonic k's wavevector is kappa_k = Omega_k (c_hat + g1_k c_perp + g2_k d_hat), g1, g2 ~ N(0,
``spread``^2): its along-wind component Omega_k alone sets the frequency Omega_k V at a fixed point,
so a fixed (hovering) point sees *exactly* the Dryden temporal spectra at speed V (a point moving
along the wind at ground speed s sees them at speed |V - s|).  The random transverse components make
the field decorrelate across the wind and with height: R(d) = sum_k var_k exp(-(spread Omega_k d)^2/2)
/ sigma^2, for u with spread = 1 equal to e^a erfc(sqrt(a)), a = d^2 / (2 L^2): 0.52 at d = L, 0.15
at 5 L, 0.08 at 10 L.  This transverse structure is a modelling choice (Dryden specifies only
along-path spectra); ``spread`` = 0 gives a one-dimensional field.
Dryden axes: u along c_hat, v along c_perp (c_hat turned 90 deg clockwise seen from above, i.e. east
for a north wind), w down; the components are mutually uncorrelated.  ``WindField.from_params`` takes
V = max(|horizontal steady wind|, ``min_convection_speed``): pure Taylor advection with the mean wind
when there is one, and in still air a pattern swept at the floor speed, which is the time dependence
that lets a hovering vehicle see turbulence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from sitl.params import EnvironmentParams

FT = 0.3048  # m per foot (MIL-HDBK-1797 low-altitude formulas are in feet)


# ----------------------------------------------------------------------------- Dryden spectra
def dryden_psd_longitudinal(omega_spatial, sigma: float, length: float):
    """One-sided Dryden longitudinal PSD, (m/s)^2 per (rad/m), at spatial frequency (rad/m)."""
    x = np.asarray(omega_spatial, dtype=float) * length
    return sigma**2 * (2.0 * length / math.pi) / (1.0 + x**2)


def dryden_psd_transverse(omega_spatial, sigma: float, length: float):
    """One-sided Dryden lateral/vertical PSD, (m/s)^2 per (rad/m), at spatial frequency (rad/m)."""
    x = np.asarray(omega_spatial, dtype=float) * length
    return sigma**2 * (length / math.pi) * (1.0 + 3.0 * x**2) / (1.0 + x**2) ** 2


def _cdf_longitudinal(x):
    """Fraction of the longitudinal variance below dimensionless wavenumber x = L Omega."""
    return (2.0 / math.pi) * np.arctan(x)


def _cdf_transverse(x):
    """Fraction of the lateral/vertical variance below x = L Omega: (2 atan x - x/(1+x^2)) / pi."""
    return (2.0 * np.arctan(x) - x / (1.0 + x**2)) / math.pi


def low_altitude_ratios(height_m: float) -> tuple[float, float]:
    """MIL-HDBK-1797 low-altitude Dryden ratios at ``height_m`` (m above ground).

    Returns ``(sigma_w / sigma_u, L_w / L_u)``.  The handbook has, with h in ft (h < 1000 ft),
    sigma_u / sigma_w = 1 / (0.177 + 0.000823 h)^0.4, L_w = h and L_u = h / (0.177 + 0.000823 h)^1.2,
    so sigma_w / sigma_u = q^0.4 and L_w / L_u = q^1.2 with q = 0.177 + 0.000823 h.  At 3 m these are
    0.509 and 0.133; at the ground q -> 0.177 (0.500 and 0.125).
    """
    q = 0.177 + 0.000823 * max(float(height_m), 0.0) / FT
    return q**0.4, q**1.2



# ----------------------------------------------------------------------------- compiled evaluation
# pack layout (``WindField.packed``), one float64 array:
#   [0:3] steady NED air velocity (m/s); [3] gust on (1/0); [4] gust start (s); [5] duration (s);
#   [6] rise time (s); [7] gust north, [8] gust east (m/s at full amplitude); [9] m = turbulence harmonics
#   over the three axes (0: none); [10:10+5m] the phase matrix KT (5, m) row-major (phase = [N, E, D, t, 1]
#   @ KT); [10+5m:10+8m] the amplitude matrix AT (m, 3) row-major (NED velocity = cos(phase) @ AT).
W_STEADY, W_GUST_ON, W_GUST_START, W_GUST_DUR, W_GUST_RISE, W_GUST_N, W_GUST_E, W_M, W_KT = 0, 3, 4, 5, 6, 7, 8, 9, 10


@njit(cache=True)
def _gust_shape(s, duration, tr):
    """``DiscreteGust.shape`` at s = t - start, the same operations."""
    if s < 0.0 or s >= duration:
        return 0.0
    if tr <= 0.0:
        return 1.0
    if s < tr:
        return 0.5 - 0.5 * math.cos(math.pi * s / tr)
    r = duration - s
    if r < tr:
        return 0.5 - 0.5 * math.cos(math.pi * r / tr)
    return 1.0


# cos for the turbulence sum, compiled to vector instructions (libm's cos is a call per harmonic: ~14 ns, twice
# the cost of this whole loop).  fdlibm's method: x = n pi/2 + r with a three-part Cody-Waite pi/2 (each of
# the first two parts has 33 significant bits, so n * part is exact for |n| < 2^20, i.e. |x| < 1.6e6 rad),
# |r| <= pi/4, then fdlibm's sin and cos polynomials and the quadrant's sign.  Error <= 2.3e-16 for |x| <
# 2e6 rad (checked against numpy's cos, tests/test_environment.py); beyond, it grows like |x| 2^-53, the
# rounding of the phase itself.  The phases of a flight: |kappa . x| + Omega V t, ~157 rad per second of
# flight at the default 25 Hz top frequency.
_PIO2_1 = 1.57079632673412561417e+00
_PIO2_2 = 6.07710050630396597660e-11
_PIO2_3 = 2.02226624871116645580e-21
_INVPIO2 = 6.36619772367581382433e-01
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11


@njit(cache=True)
def cos_array(x, out):
    """out[j] = cos(x[j]) (see above: fdlibm's reduction and polynomials, one vectorisable loop)."""
    for j in range(x.shape[0]):
        v = x[j]
        n = np.floor(v * _INVPIO2 + 0.5)      # (a float: math.floor is an int in numba, wrong for inf)
        r = ((v - n * _PIO2_1) - n * _PIO2_2) - n * _PIO2_3
        z = r * r
        s = r + r * z * (_S1 + z * (_S2 + z * (_S3 + z * (_S4 + z * (_S5 + z * _S6)))))
        c = 1.0 - 0.5 * z + z * z * (_C1 + z * (_C2 + z * (_C3 + z * (_C4 + z * (_C5 + z * _C6)))))
        q = np.int64(n) & 3
        c = s if (q & 1) != 0 else c
        out[j] = -c if ((q + 1) & 2) != 0 else c


@njit(cache=True)
def _turbulence_sum(t, north, east, down, W, out):
    """The turbulent NED velocity of the packed field ``W`` into out[0:3] (overwritten): the phases, their
    cosines (``cos_array``), then the amplitude sum harmonic by harmonic."""
    m = int(W[W_M])
    k = W_KT
    ph = np.empty(m)
    cs = np.empty(m)      # (not in place: an aliased output would keep the loop from vectorising)
    for j in range(m):
        ph[j] = north * W[k + j] + east * W[k + m + j] + down * W[k + 2 * m + j] + t * W[k + 3 * m + j] \
            + W[k + 4 * m + j]
    cos_array(ph, cs)
    o0 = 0.0
    o1 = 0.0
    o2 = 0.0
    a = W_KT + 5 * m
    for j in range(m):
        c = cs[j]
        o0 += c * W[a + 3 * j]
        o1 += c * W[a + 3 * j + 1]
        o2 += c * W[a + 3 * j + 2]
    out[0] = o0
    out[1] = o1
    out[2] = o2


@njit(cache=True)
def wind_kernel(t, north, east, down, W, out):
    """NED air velocity (m/s) of the packed field ``W`` at time t (s) and NED position (m) into out[0:3]:
    turbulence + steady wind, then the gust (``WindField.velocity``'s order of operations)."""
    if W[W_M] > 0.0:
        _turbulence_sum(t, north, east, down, W, out)
        out[0] += W[0]
        out[1] += W[1]
        out[2] += W[2]
    else:
        out[0] = W[0]
        out[1] = W[1]
        out[2] = W[2]
    if W[W_GUST_ON] != 0.0:
        f = _gust_shape(t - W[W_GUST_START], W[W_GUST_DUR], W[W_GUST_RISE])
        if f != 0.0:
            out[0] += f * W[W_GUST_N]
            out[1] += f * W[W_GUST_E]


def _pack(steady, gust, turbulence) -> np.ndarray:
    m = 0 if turbulence is None else turbulence._kt.shape[1]
    W = np.zeros(W_KT + 8 * m)
    W[0:3] = steady
    if gust is not None:
        W[W_GUST_ON:W_GUST_E + 1] = (1.0, gust.start, gust.duration, gust.rise_time, gust._north, gust._east)
    W[W_M] = m
    if m:
        W[W_KT:W_KT + 5 * m] = turbulence._kt.ravel()
        W[W_KT + 5 * m:] = turbulence._at.ravel()
    return W


# ----------------------------------------------------------------------------- components
def _as_times(t_array) -> np.ndarray:
    return np.atleast_1d(np.asarray(t_array, dtype=float))


def _as_positions(pos_array, n: int) -> np.ndarray:
    p = np.asarray(pos_array, dtype=float)
    if p.ndim == 1:
        p = np.broadcast_to(p, (n, 3))
    if p.shape != (n, 3):
        raise ValueError(f"positions must have shape (3,) or ({n}, 3), got {p.shape}")
    return p


class SteadyWind:
    """Constant NED air velocity (m/s), the same everywhere and at all times."""

    def __init__(self, north: float = 0.0, east: float = 0.0, down: float = 0.0):
        self._v = np.array([north, east, down], dtype=float)
        self._v.setflags(write=False)

    @property
    def vector(self) -> np.ndarray:
        """The NED air velocity (m/s), a read-only array of shape (3,)."""
        return self._v

    def velocity(self, t: float, pos_ned=None) -> np.ndarray:
        """NED air velocity (m/s), shape (3,); ``t`` (s) and ``pos_ned`` (m) are ignored."""
        return self._v.copy()

    def velocity_batch(self, t_array, pos_array=None) -> np.ndarray:
        """NED air velocity (m/s), shape (len(t_array), 3)."""
        return np.tile(self._v, (_as_times(t_array).size, 1))


class DiscreteGust:
    """Horizontal discrete gust: ``speed`` m/s blowing toward ``direction`` (rad from north, toward east).

    The gust is non-zero only for ``start <= t < start + duration`` (s), whatever the edges.  With
    ``rise_time == 0`` the edges are sharp steps.  With ``rise_time > 0`` the amplitude rises as
    ``(1 - cos(pi s / rise_time)) / 2`` over the first ``rise_time`` seconds (s = t - start), holds, and
    decays by the mirror image over the last ``rise_time`` seconds; a rise time longer than half the
    duration is cut to half the duration (a pure 1-cosine pulse).  Uniform in space.
    """

    def __init__(self, speed: float, direction: float, start: float, duration: float, rise_time: float = 0.0):
        if duration < 0 or rise_time < 0:
            raise ValueError("gust duration and rise_time must be >= 0")
        self.speed = float(speed)
        self.direction = float(direction)
        self.start = float(start)
        self.duration = float(duration)
        self.rise_time = min(float(rise_time), 0.5 * self.duration)
        self._north = self.speed * math.cos(self.direction)
        self._east = self.speed * math.sin(self.direction)

    def shape(self, t: float) -> float:
        """Dimensionless gust envelope in [0, 1] at time ``t`` (s)."""
        s = t - self.start
        if s < 0.0 or s >= self.duration:
            return 0.0
        tr = self.rise_time
        if tr <= 0.0:
            return 1.0
        if s < tr:
            return 0.5 - 0.5 * math.cos(math.pi * s / tr)
        r = self.duration - s
        if r < tr:
            return 0.5 - 0.5 * math.cos(math.pi * r / tr)
        return 1.0

    def shape_batch(self, t_array) -> np.ndarray:
        """Vectorised ``shape`` for an array of times (s)."""
        s = _as_times(t_array) - self.start
        inside = (s >= 0.0) & (s < self.duration)
        tr = self.rise_time
        if tr <= 0.0:
            return inside.astype(float)
        up = 0.5 - 0.5 * np.cos(math.pi * np.clip(s / tr, 0.0, 1.0))
        down = 0.5 - 0.5 * np.cos(math.pi * np.clip((self.duration - s) / tr, 0.0, 1.0))
        return np.where(inside, np.minimum(up, down), 0.0)

    def velocity(self, t: float, pos_ned=None) -> np.ndarray:
        """NED air velocity of the gust (m/s), shape (3,); ``pos_ned`` is ignored."""
        f = self.shape(t)
        return np.array([f * self._north, f * self._east, 0.0])

    def velocity_batch(self, t_array, pos_array=None) -> np.ndarray:
        """NED gust velocity (m/s), shape (len(t_array), 3)."""
        f = self.shape_batch(t_array)
        return np.stack([f * self._north, f * self._east, np.zeros_like(f)], axis=1)


class DrydenTurbulence:
    """Seeded Dryden turbulence field (m/s, NED) as a sum of random-phase cosines (see module docstring).

    Parameters (SI):
        sigma_h: RMS of the horizontal components u (along-wind) and v (cross-wind), m/s.
        sigma_v: RMS of the vertical component w, m/s.
        length_h: Dryden length scale of u and v, m (MIL-F-8785C form, L_v = L_u).
        length_v: Dryden length scale of w, m.
        seed: seed of ``numpy.random.default_rng``; all random numbers are drawn here, once.
        mean_speed: convection speed V of the frozen field past a fixed point, m/s (> 0).
        direction: convection direction, rad from north toward east (the direction the air moves to).
        n_harmonics: cosines per axis.
        max_frequency: highest temporal frequency at a fixed point, Hz (sets x_max = 2 pi f L / V, but
            at least 1000 x_min).
        x_min: lowest bin edge of L Omega (the first bin absorbs the variance below it).
        spread: RMS of the transverse wavevector components relative to the along-wind one.
    """

    def __init__(
        self,
        sigma_h: float,
        sigma_v: float,
        length_h: float,
        length_v: float,
        seed: int,
        mean_speed: float,
        *,
        direction: float = 0.0,
        n_harmonics: int = 128,
        max_frequency: float = 25.0,
        x_min: float = 1e-2,
        spread: float = 1.0,
    ):
        if sigma_h < 0 or sigma_v < 0:
            raise ValueError("turbulence sigmas must be >= 0")
        if length_h <= 0 or length_v <= 0:
            raise ValueError("turbulence length scales must be > 0")
        if not mean_speed > 0:
            raise ValueError("mean_speed (convection speed of the frozen field) must be > 0 m/s")
        if n_harmonics < 2:
            raise ValueError("n_harmonics must be >= 2")
        self.sigma_h = float(sigma_h)
        self.sigma_v = float(sigma_v)
        self.length_h = float(length_h)
        self.length_v = float(length_v)
        self.seed = seed
        self.mean_speed = float(mean_speed)
        self.direction = float(direction)
        self.n_harmonics = int(n_harmonics)
        self.max_frequency = float(max_frequency)

        rng = np.random.default_rng(seed)
        n = self.n_harmonics
        c, s = math.cos(self.direction), math.sin(self.direction)
        v_conv = self.mean_speed
        # Dryden axes in NED: u along the convection direction, v 90 deg clockwise, w down.
        axes_ned = (np.array([c, s, 0.0]), np.array([-s, c, 0.0]), np.array([0.0, 0.0, 1.0]))
        specs = (
            (self.sigma_h, self.length_h, _cdf_longitudinal),
            (self.sigma_h, self.length_h, _cdf_transverse),
            (self.sigma_v, self.length_v, _cdf_transverse),
        )
        k_rows, amp_cols, omegas = [], [], []
        for axis_ned, (sigma, length, cdf) in zip(axes_ned, specs, strict=True):
            x_max = max(2.0 * math.pi * self.max_frequency * length / v_conv, 1e3 * x_min)
            edges = np.geomspace(x_min, x_max, n + 1)
            jitter = rng.random(n)
            phase = rng.uniform(0.0, 2.0 * math.pi, n)
            g = rng.standard_normal((n, 2)) * spread
            x = edges[:-1] * (edges[1:] / edges[:-1]) ** jitter  # log-uniform inside each bin
            frac = cdf(edges)
            frac[0], frac[-1] = 0.0, 1.0  # first bin down to 0, last bin up to infinity
            amp = sigma * np.sqrt(2.0 * np.diff(frac))  # variance a^2/2 = sigma^2 * bin fraction
            om = x / length  # along-wind wavenumber, rad/m
            # wavevector kappa = Omega (c_hat + g1 c_perp + g2 d_hat), NED components
            kn = om * (c - g[:, 0] * s)
            ke = om * (s + g[:, 0] * c)
            kd = om * g[:, 1]
            # phase = kappa . x - Omega V t + phi  (kappa . c = Omega V)
            k_rows.append(np.column_stack([kn, ke, kd, -om * v_conv, phase]))
            amp_cols.append(axis_ned[:, None] * amp[None, :])
            omegas.append(om)
        # Stored transposed so that one call is two row-vector products and one cos:
        # phase = [N, E, D, t, 1] @ KT (3n,), NED velocity = cos(phase) @ AT (3,).
        self._kt = np.ascontiguousarray(np.vstack(k_rows).T)  # (5, 3n)
        self._at = np.ascontiguousarray(np.hstack(amp_cols).T)  # (3n, 3)
        self._kt.setflags(write=False)
        self._at.setflags(write=False)
        self.wavenumbers = tuple(omegas)  # along-wind wavenumbers (rad/m) of the u, v, w harmonics
        self._packed = _pack(np.zeros(3), None, self)     # the turbulence alone, for ``velocity``
        self._packed.setflags(write=False)

    # -- evaluation
    def velocity(self, t: float, pos_ned: Sequence[float]) -> np.ndarray:
        """Turbulent NED air velocity (m/s), shape (3,), at time ``t`` (s) and NED position (m)."""
        north, east, down = pos_ned
        out = np.empty(3)
        _turbulence_sum(float(t), float(north), float(east), float(down), self._packed, out)
        return out

    def velocity_batch(self, t_array, pos_array, chunk: int = 4096) -> np.ndarray:
        """Vectorised ``velocity``: times (s) shape (M,), NED positions (m) shape (M, 3) or (3,).

        Returns shape (M, 3).  Equal to ``velocity`` to rounding (numpy/BLAS, another summation order).
        """
        t = _as_times(t_array)
        p = _as_positions(pos_array, t.size)
        out = np.empty((t.size, 3))
        kt, at = self._kt, self._at
        for i in range(0, t.size, chunk):
            j = min(i + chunk, t.size)
            x = np.column_stack([p[i:j], t[i:j], np.ones(j - i)])
            out[i:j] = np.cos(x @ kt) @ at
        return out

    # -- analytic reference
    def psd_ned(self, freq_hz) -> np.ndarray:
        """Analytic one-sided temporal PSD at a fixed point, (m/s)^2/Hz, shape (3, len(freq_hz)), NED.

        Phi(f) = 2 pi Phi_spatial(2 pi f / V) / V, with u and v rotated into north/east.
        """
        f = np.atleast_1d(np.asarray(freq_hz, dtype=float))
        om = 2.0 * math.pi * f / self.mean_speed
        scale = 2.0 * math.pi / self.mean_speed
        pu = scale * dryden_psd_longitudinal(om, self.sigma_h, self.length_h)
        pv = scale * dryden_psd_transverse(om, self.sigma_h, self.length_h)
        pw = scale * dryden_psd_transverse(om, self.sigma_v, self.length_v)
        c2, s2 = math.cos(self.direction) ** 2, math.sin(self.direction) ** 2
        return np.vstack([c2 * pu + s2 * pv, s2 * pu + c2 * pv, pw])

    def band_variance_ned(self, f_lo: float, f_hi: float) -> np.ndarray:
        """Analytic variance, (m/s)^2, between f_lo and f_hi (Hz) at a fixed point, NED, shape (3,)."""
        def frac(cdf, length):
            x = 2.0 * math.pi * np.array([f_lo, f_hi]) * length / self.mean_speed
            return float(np.diff(cdf(x))[0])

        vu = self.sigma_h**2 * frac(_cdf_longitudinal, self.length_h)
        vv = self.sigma_h**2 * frac(_cdf_transverse, self.length_h)
        vw = self.sigma_v**2 * frac(_cdf_transverse, self.length_v)
        c2, s2 = math.cos(self.direction) ** 2, math.sin(self.direction) ** 2
        return np.array([c2 * vu + s2 * vv, s2 * vu + c2 * vv, vw])


class WindField:
    """Total NED air velocity (m/s): steady wind + optional discrete gust + optional turbulence."""

    #: Still-air floor of the turbulence convection speed (m/s) used by ``from_params`` -- a modelling
    #: choice near the low end of the winds measured during Ingenuity's first flight (2.4-5.9 m/s).
    MIN_CONVECTION_SPEED = 2.0
    #: Height (m) at which the MIL-HDBK-1797 low-altitude ratios are evaluated by ``from_params``.
    REFERENCE_HEIGHT = 3.0

    def __init__(
        self,
        steady: SteadyWind | None = None,
        gust: DiscreteGust | None = None,
        turbulence: DrydenTurbulence | None = None,
    ):
        self.steady = steady if steady is not None else SteadyWind()
        self.gust = gust if gust is not None and gust.speed != 0.0 and gust.duration > 0.0 else None
        self.turbulence = turbulence
        self._v0 = self.steady.vector
        self._packed = self.packed()

    @classmethod
    def from_params(
        cls,
        env: EnvironmentParams,
        seed: int,
        *,
        min_convection_speed: float | None = None,
        reference_height: float | None = None,
        **turbulence_options,
    ) -> WindField:
        """Build the wind of ``env`` with turbulence seeded by ``seed``.

        Turbulence (only if ``turbulence_intensity`` > 0): sigma_h = ``turbulence_intensity``,
        L_h = ``turbulence_length``; sigma_v = sigma_h * q^0.4 and L_v = L_h * q^1.2 with the
        MIL-HDBK-1797 low-altitude q at ``reference_height`` (default 3 m: sigma_v = 0.509 sigma_h,
        L_v = 0.133 L_h), see ``low_altitude_ratios``.  Convected toward the steady horizontal wind's
        direction (north in still air) at max(|wind|, ``min_convection_speed``) (default 2 m/s).
        Extra keywords go to ``DrydenTurbulence`` (``n_harmonics``, ``max_frequency``, ...).
        """
        steady = SteadyWind(env.wind_north, env.wind_east, env.wind_down)
        gust = DiscreteGust(env.gust_speed, env.gust_direction, env.gust_start, env.gust_duration,
                            env.gust_rise_time)
        turb = None
        if env.turbulence_intensity > 0.0:
            v_min = cls.MIN_CONVECTION_SPEED if min_convection_speed is None else float(min_convection_speed)
            h_ref = cls.REFERENCE_HEIGHT if reference_height is None else float(reference_height)
            w_h = math.hypot(env.wind_north, env.wind_east)
            direction = math.atan2(env.wind_east, env.wind_north) if w_h > 0.0 else 0.0
            sig_ratio, len_ratio = low_altitude_ratios(h_ref)
            turb = DrydenTurbulence(
                sigma_h=env.turbulence_intensity,
                sigma_v=env.turbulence_intensity * sig_ratio,
                length_h=env.turbulence_length,
                length_v=env.turbulence_length * len_ratio,
                seed=seed,
                mean_speed=max(w_h, v_min),
                direction=direction,
                **turbulence_options,
            )
        return cls(steady, gust, turb)

    def packed(self) -> np.ndarray:
        """The field as one float64 array for ``wind_kernel`` (layout: ``W_*`` above), built from the current
        components (a copy: later changes to the components need a new ``packed()``)."""
        return _pack(self.steady.vector, self.gust, self.turbulence)

    def velocity(self, t: float, pos_ned: Sequence[float]) -> np.ndarray:
        """NED air velocity (m/s), a new array of shape (3,), at time ``t`` (s) and NED position (m)."""
        north, east, down = pos_ned
        v = np.empty(3)
        wind_kernel(float(t), float(north), float(east), float(down), self._packed, v)
        return v

    def velocity_batch(self, t_array, pos_array) -> np.ndarray:
        """Vectorised ``velocity``: times (s) shape (M,), NED positions (m) (M, 3) or (3,) -> (M, 3)."""
        t = _as_times(t_array)
        out = self.steady.velocity_batch(t)
        if self.gust is not None:
            out += self.gust.velocity_batch(t)
        if self.turbulence is not None:
            out += self.turbulence.velocity_batch(t, pos_array)
        return out
