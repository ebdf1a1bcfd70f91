"""Fit the model's uncertain parameters to an identified hover model (thesis sec. 3.4).

The identified model (M, F, G as in eq. 10, from a file) and our linearisation are compared through their
frequency responses from the four inputs to the states they share.  The optimiser minimises a smooth
surrogate of the nu-gap: the weighted difference W_l(w) (P(jw) - P_id(jw)) W_r(w) on a log grid, with the
chordal-distance weights W_l = (I + P_id P_id^*)^{-1/2}, W_r = (I + P_id^* P_id)^{-1/2} of the identified
model held fixed (the nu-gap is the max over frequency of that weighted norm when the weights use both
models; the max is not smooth, the sum of squares is).  Bounded trust-region least squares
(scipy ``least_squares``, method "trf") over the parameters scaled by their nominal size.  The gap metric
and nu-gap before and after are then computed exactly (``sitl.analysis.gap``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.linalg import sqrtm
from scipy.optimize import least_squares

from ..params import EnvironmentParams, ParamError, VehicleParams
from ..plant import PlantError
from .linear_model import LinearModel, ModelFileError
from .linearize import linearize
from .trim import TrimError, trim_hover

DEFAULT_FIT_PARAMS = (
    "flap_time_constant",
    "flap_coupling_ab",
    "flap_cyclic_gain",
    "hub_stiffness",
    "flap_blowback",
    "interaction",
    "drag_area_z",
    "downwash_factor",
    "damping_nr",
    "inertia_xx",
    "inertia_yy",
    "inertia_zz",
)
FREQS = np.logspace(-1.0, 2.0, 45)  # rad/s: the low-frequency band the quasi-steady model is meant for


@dataclass
class FitResult:
    names: list[str]
    before: dict[str, float]
    after: dict[str, float]
    gap_before: float
    gap_after: float
    nugap_before: float
    nugap_after: float
    cost_before: float
    cost_after: float
    vehicle: VehicleParams
    message: str

    def summary(self) -> dict:
        return {
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "nugap_before": self.nugap_before,
            "nugap_after": self.nugap_after,
            "parameters": {
                n: {"before": self.before[n], "after": self.after[n],
                    "change_pct": 100.0 * (self.after[n] - self.before[n]) / self.before[n]
                    if self.before[n] != 0 else None}
                for n in self.names
            },
            "cost_before": self.cost_before,
            "cost_after": self.cost_after,
            "optimizer": self.message,
        }


def _freq_response(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> np.ndarray:
    n = A.shape[0]
    s = 1j * w[:, None, None]
    return np.linalg.solve(s * np.eye(n)[None] - A[None], np.broadcast_to(B, (len(w), *B.shape)))


def _common_rows(ident: LinearModel, ours: LinearModel) -> list[int]:
    missing = [s for s in ident.states if s not in ours.states]
    if missing:
        raise ModelFileError(f"identified model has states our model lacks: {missing}")
    if list(ident.inputs) != list(ours.inputs):
        raise ModelFileError(f"identified model inputs {ident.inputs} differ from ours {ours.inputs}")
    return [ours.states.index(s) for s in ident.states]


def _project(lm: LinearModel, rows: list[int]) -> tuple:
    A, B = lm.A, lm.B
    n = A.shape[0]
    C = np.eye(n)[rows]
    return A, B, C, np.zeros((len(rows), B.shape[1]))


def search_bounds(x0, lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """The fitter's box: a factor 4 either way of each nominal value x0 (so a parameter keeps its sign:
    [x0/4, 4 x0] for x0 > 0, [4 x0, x0/4] for x0 < 0; [-0.75, 3] about a zero nominal), inside the
    parameter's own range [lo, hi] and always containing x0."""
    x0, lo, hi = (np.asarray(a, dtype=float) for a in (x0, lo, hi))
    scale = np.where(np.abs(x0) > 1e-9, np.abs(x0), 1.0)
    neg = x0 < -1e-9
    down = np.where(neg, 3.0, 0.75) * scale      # x0 - down: x0/4 for x0 > 0, 4 x0 for x0 < 0
    up = np.where(neg, 0.75, 3.0) * scale        # x0 + up: 4 x0 for x0 > 0, x0/4 for x0 < 0
    b_lo = np.minimum(np.maximum(lo, x0 - down), x0)
    b_hi = np.maximum(np.minimum(hi, x0 + up), x0)
    return b_lo, b_hi


def fit(ident: LinearModel, vehicle: VehicleParams, env: EnvironmentParams,
        names=DEFAULT_FIT_PARAMS, max_nfev: int = 60) -> FitResult:
    from .gap import gap_metrics

    names = list(names)
    fields = {f.name: f for f in dataclasses.fields(vehicle)}
    for n in names:
        if n not in fields:
            raise ParamError(f"cannot fit {n!r}: not a vehicle parameter")
    flapping = len(ident.states) > 9
    x0 = np.array([getattr(vehicle, n) for n in names], dtype=float)
    scale = np.where(np.abs(x0) > 1e-9, np.abs(x0), 1.0)
    lo, hi = search_bounds(x0, np.array([fields[n].metadata["min"] for n in names]),
                           np.array([fields[n].metadata["max"] for n in names]))

    Pid_c = _freq_response(ident.A, ident.B, FREQS)  # the identified model's outputs are its states
    ours0 = linearize(vehicle, env, flapping=flapping)
    rows = _common_rows(ident, ours0)
    ny, nu = Pid_c.shape[1], Pid_c.shape[2]
    Wl = np.empty((len(FREQS), ny, ny), dtype=complex)
    Wr = np.empty((len(FREQS), nu, nu), dtype=complex)
    for k in range(len(FREQS)):
        Pk = Pid_c[k]
        Wl[k] = np.linalg.inv(sqrtm(np.eye(ny) + Pk @ Pk.conj().T))
        Wr[k] = np.linalg.inv(sqrtm(np.eye(nu) + Pk.conj().T @ Pk))

    trim_guess = [None]

    def model_of(z) -> LinearModel:
        vals = dict(zip(names, (x0 + z * scale).tolist(), strict=True))
        v = dataclasses.replace(vehicle, **vals)
        tr = trim_hover(v, env, initial=trim_guess[0])
        trim_guess[0] = [tr.u[0], tr.u[3], tr.u[1], tr.u[2], tr.roll, tr.pitch]
        return linearize(v, env, flapping=flapping, trim=tr, method="central")

    def residual(z):
        try:
            lm = model_of(z)
        except (TrimError, PlantError):
            return np.full(2 * len(FREQS) * ny * nu, 10.0)
        P = _freq_response(lm.A, lm.B, FREQS)[:, rows, :]
        E = Wl @ (P - Pid_c) @ Wr
        return np.concatenate([E.real.ravel(), E.imag.ravel()]) / np.sqrt(len(FREQS))

    z0 = np.zeros(len(names))
    r0 = residual(z0)
    sol = least_squares(residual, z0, bounds=((lo - x0) / scale, (hi - x0) / scale), method="trf",
                        x_scale=1.0, diff_step=1e-4, max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    z = sol.x
    fitted = dataclasses.replace(vehicle, **dict(zip(names, (x0 + z * scale).tolist(), strict=True)))
    ours1 = linearize(fitted, env, flapping=flapping)
    sid = ident.ss()
    g0, nu0 = gap_metrics(_project(ours0, rows), sid)
    g1, nu1 = gap_metrics(_project(ours1, rows), sid)
    return FitResult(
        names=names,
        before={n: float(getattr(vehicle, n)) for n in names},
        after={n: float(getattr(fitted, n)) for n in names},
        gap_before=float(g0), gap_after=float(g1), nugap_before=float(nu0), nugap_after=float(nu1),
        cost_before=float(0.5 * r0 @ r0), cost_after=float(sol.cost), vehicle=fitted, message=sol.message,
    )
