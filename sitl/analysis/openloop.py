"""Open-loop responses to cyclic steps (thesis Fig. 3): roll and pitch moments and rates.

From hover trim (free flight, still air) a step of ``step_deg`` is applied to one cyclic channel at
t = ``t_step``; the nonlinear model (RK4 at the physics rate, servos and flapping dynamic) and the linear
models (quasi-steady 9-state, and 13-state with flapping) are simulated side by side.  Moments are the
total body moments about the CG, L = Ixx pdot + (Izz - Iyy) q r etc. (N m); rates in rad/s.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import StateSpace, lsim

from ..params import EnvironmentParams, VehicleParams
from ..plant import Plant
from .linear_model import LinearModel
from .linearize import linearize
from .trim import trim_hover

CHANNELS = {"theta_lc": 1, "theta_ls": 2}
T_STEP = 0.05                 # s: step time
METRIC_WINDOW = (0.1, 0.3)    # s after the step: the window ``metrics`` averages over
MAX_DURATION = 60.0           # s: longer runs only fill memory (the cyclic step diverges in seconds)


class OpenLoopError(ValueError):
    """A request the open-loop run cannot answer (duration too short to measure, step out of range)."""


def check_request(vehicle: VehicleParams, step_deg: float, duration: float, t_step: float = T_STEP) -> None:
    """Refuse steps and durations the run cannot measure (one-line reasons)."""
    need = t_step + METRIC_WINDOW[1]
    if not (math.isfinite(duration) and need <= duration <= MAX_DURATION):
        raise OpenLoopError(f"duration {duration:g} s: must be between {need:g} s (step at {t_step:g} s plus the "
                            f"{METRIC_WINDOW[1]:g} s the metrics average over) and {MAX_DURATION:g} s")
    limit = math.degrees(vehicle.cyclic_max)
    if not (math.isfinite(step_deg) and step_deg != 0.0 and abs(step_deg) <= limit):
        raise OpenLoopError(f"step {step_deg:g} deg: must be non-zero and within the +-{limit:.1f} deg cyclic range")


def _moments(plant: Plant, x, u) -> tuple[float, float]:
    xdot, _ = plant.derivatives(x, u)
    v = plant.vehicle
    p, q, r = x[10:13]
    L = v.inertia_xx * xdot[10] + (v.inertia_zz - v.inertia_yy) * q * r
    M = v.inertia_yy * xdot[11] + (v.inertia_xx - v.inertia_zz) * r * p
    return float(L), float(M)


def _linear_response(lm: LinearModel, t: np.ndarray, uin: np.ndarray) -> dict:
    A, B = lm.A, lm.B
    n = A.shape[0]
    sys = StateSpace(A, B, np.eye(n), np.zeros((n, B.shape[1])))
    _, y, _ = lsim(sys, uin, t)
    i_p, i_q = lm.index("p"), lm.index("q")
    xdot = (A @ y.T + B @ uin.T).T
    L = lm.M[i_p, i_p] * xdot[:, i_p]
    M = lm.M[i_q, i_q] * xdot[:, i_q]
    return {"p": y[:, i_p], "q": y[:, i_q], "L": L, "M": M}


def openloop(vehicle: VehicleParams, env: EnvironmentParams, step_deg: float = 1.0, duration: float = 1.0,
             t_step: float = T_STEP, dt: float = 1e-3, every: int = 5) -> dict:
    """Responses of the nonlinear and linear models to cyclic steps; arrays sampled every ``every`` steps."""
    check_request(vehicle, step_deg, duration, t_step)
    trim = trim_hover(vehicle, env)
    lin9 = linearize(vehicle, env, trim=trim)
    lin13 = linearize(vehicle, env, trim=trim, flapping=True)
    plant = Plant(vehicle, env)
    n = int(round(duration / dt))
    t = np.arange(n + 1) * dt
    step = math.radians(step_deg)
    result: dict = {"t": t[::every].tolist(), "step_deg": step_deg, "t_step": t_step, "channels": {}}
    for name, idx in CHANNELS.items():
        x = plant.hover_state(50.0, trim)
        recs = {"p": [], "q": [], "L": [], "M": []}
        for k in range(n + 1):
            u = trim.u.copy()
            if t[k] >= t_step:
                u[idx] += step
            L, M = _moments(plant, x, u)
            recs["p"].append(x[10])
            recs["q"].append(x[11])
            recs["L"].append(L)
            recs["M"].append(M)
            if k < n:
                x = plant.step(x, u, t[k], dt)
        du = np.zeros((n + 1, 4))
        du[t >= t_step, idx] = step
        ch = {"nonlinear": {k: np.asarray(v)[::every].tolist() for k, v in recs.items()}}
        for label, lm in (("linear", lin9), ("linear_flapping", lin13)):
            resp = _linear_response(lm, t, du)
            ch[label] = {k: np.asarray(v)[::every].tolist() for k, v in resp.items()}
        result["channels"][name] = ch
    return result


def metrics(result: dict) -> dict:
    """Per channel: the mean on-axis moment after the step from each model, and their relative difference."""
    out = {}
    t = np.asarray(result["t"])
    window = (t > result["t_step"] + METRIC_WINDOW[0]) & (t < result["t_step"] + METRIC_WINDOW[1])
    for name, ch in result["channels"].items():
        axis = "L" if name == "theta_lc" else "M"
        nl = float(np.mean(np.asarray(ch["nonlinear"][axis])[window]))
        li = float(np.mean(np.asarray(ch["linear"][axis])[window]))
        out[name] = {f"{axis}_nonlinear_Nm": nl, f"{axis}_linear_Nm": li,
                     "relative_difference": abs(nl - li) / max(abs(li), 1e-12)}
    return out


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(result["t"])
    fig, axes = plt.subplots(2, 4, figsize=(19, 7), sharex=True)
    cols = (("L", "roll moment L (N m)"), ("M", "pitch moment M (N m)"), ("p", "roll rate p (rad/s)"),
            ("q", "pitch rate q (rad/s)"))
    for row, (name, ch) in enumerate(result["channels"].items()):
        for col, (key, label) in enumerate(cols):
            ax = axes[row, col]
            ax.plot(t, ch["nonlinear"][key], label="nonlinear", lw=1.0)
            ax.plot(t, ch["linear_flapping"][key], "--", label="linear, flapping states", lw=1.0)
            ax.plot(t, ch["linear"][key], "k:", label="linear, quasi-steady rotor", lw=1.5)
            ax.set_title(f"{result['step_deg']:g} deg step in {name}: {label}", fontsize=9)
            ax.grid(True, alpha=0.4)
            if row == 1:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
