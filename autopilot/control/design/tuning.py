"""Tuning of both controllers on the hover model, loop by loop, at chosen crossover frequencies.

Each loop is tuned on its decoupled channel of the design model (thesis sec. 4.1: "decoupled dynamics for
each axis"), including the servo lag and one sample of computational delay, by solving
|L(j w_c)| = 1 and arg L(j w_c) = -180 deg + PM_target: for the PIDs (baseline) for the proportional and
derivative gains, the integral zero being placed at w_c / ratio and the derivative filter at N w_c; for the
PIs (nonlinear controller) for the proportional gain and the integral zero (``tune_pi``).  Margins are then checked
on the coupled model (``loops.py``, ``__main__``), with the flapping states when asked.

Design model: the shipped 13-state model with flapping (``<vehicle>_hover_flapping.json``), which matches
the nonlinear plant, not the 9-state quasi-steady one the allocation inverts.  A channel is the response
from the channel's demand (angular or vertical acceleration, through the allocation of the 9-state model)
to its rate, with the rigid-body states of the other axes removed and the rotor (flapping) states kept.
Between 3 and 24 rad/s the 9-state roll/pitch channel is ~1.6x too strong (at 12 rad/s: |G| 0.081 vs
0.0505 and phase -76 vs -81 deg; the roll subsidence is -3.42 vs -2.39 1/s): rate loops tuned on it for
12 rad/s cross at ~7.7 rad/s on the plant.  Heave and yaw channels agree between the two models to four
digits, so only roll and pitch change.

Crossover choices (rad/s) and why:
  * roll/pitch (baseline attitude PD 7, nonlinear rate PI 12): the fastest loops; a decade below the servo
    bandwidth (60 rad/s) and more than a decade below the lightly damped flap modes (~255 rad/s, zeta ~0.013),
    two decades below the 500 Hz sample rate (3140 rad/s), so the delay costs < 2 deg of phase;
  * yaw 3 and heave 2.5: the thrust and torque channels are slow (Z_w ~ -0.18, N_r ~ -0.14 1/s) and
    collective authority is shared between them; 2.5-3 rad/s keeps the collectives well inside their range
    for 1 m / 10 deg steps;
  * horizontal position (baseline 1.2 with PM 45: a higher PM target on this 1/s^2-like channel puts the
    PD zero so low that a slow real closed-loop pole makes 2 % settling take > 8 s; nonlinear velocity 1.7
    with position 0.6): a factor ~6 below the attitude loop it commands, the usual cascade separation.
    The nonlinear velocity loop sits at 1.7 rather than 1.6 for the 8 s settling budget off nominal: at
    1.6 the horizontal hover-steps settle in 6.99 s at nominal but 8.11 s at density 0.0145 with the
    inertia x0.8 (a slow tail just outside the 2 % band); at 1.7 the nominal settles in 3.34 s and the
    robustness sweep (``bench/robustness.py``) stays inside 8 s.
"""

from __future__ import annotations

import math

import control
import numpy as np
from scipy.optimize import fsolve

from ...hover_model import HoverModel
from ..gains import BaselineGains, NonlinearGains
from ..pid import PIDGains
from .loops import CONTROL_RATE

BASELINE_SPEC = {
    # loop: (crossover rad/s, phase margin deg, integral ratio w_c/w_i (0 = no I), derivative filter N)
    "roll": (7.0, 55.0, 0.0, 10.0),
    "pitch": (7.0, 55.0, 0.0, 10.0),
    "yaw": (3.0, 60.0, 8.0, 10.0),
    "heave": (2.5, 60.0, 8.0, 10.0),
    "horizontal": (1.2, 45.0, 8.0, 10.0),
}
NONLINEAR_SPEC = {
    # PI loops: (crossover rad/s, phase margin deg); the margin fixes the integral zero (``tune_pi``).
    # 75-80 deg put the integral zeros a factor ~4-6 below crossover: the integrators trim out the
    # feed-forward error without the overshoot a 60 deg PI zero (factor ~2) adds to the steps.
    "rate_rp": (12.0, 75.0),
    "rate_yaw": (5.0, 75.0),
    "att_rp": 4.0,                    # attitude P (1/s): w_c of the attitude loop around the rate loop
    "att_yaw": 1.6,
    "vel_horizontal": (1.7, 60.0),
    "pos_horizontal": 0.6,
    "vel_vertical": (2.0, 80.0),
    "pos_vertical": 0.7,
}


def actuator_tf(model: HoverModel) -> control.TransferFunction:
    ws = model.servo_bandwidth
    num, den = control.pade(1.0 / CONTROL_RATE, 1)
    return control.tf([ws], [1.0, ws]) * control.tf(num, den)


def _diag(model: HoverModel, name: str) -> float:
    i = model.idx(name)
    return float(model.A[i, i])


def _freq(sys, w: float) -> complex:
    return complex(np.squeeze(sys(1j * w)))


def rate_channel(model: HoverModel, design: HoverModel, axis: str) -> control.TransferFunction:
    """Angular acceleration demand (rad/s^2) on ``axis`` ("p", "q" or "r") -> body rate (rad/s), decoupled.

    The demand goes through the allocation of ``model`` (mixing column ``I K``), the plant is ``design``'s
    sub-system of the rate and the rotor states (states beyond the nine rigid-body ones).  For a 9-state
    design model equal to ``model`` this is 1 / (s - A_pp)."""
    col = {"p": 1, "q": 2, "r": 3}[axis]
    from .loops import _mix_block

    mix = np.asarray(_mix_block(model).D)[:, col]           # demand -> [s0, lc, ls, a0] (rad per rad/s^2)
    rigid = ("u", "v", "w", "phi", "theta", "psi", "p", "q", "r")
    keep = [design.idx(axis)] + [i for i, n in enumerate(design.states) if n not in rigid]
    A = design.A[np.ix_(keep, keep)]
    B = (design.B[keep] @ mix).reshape(-1, 1)
    C = np.eye(len(keep))[:1]
    return control.minreal(control.ss2tf(control.ss(A, B, C, np.zeros((1, 1)))), verbose=False)


def tune_pid(G, wc: float, pm_deg: float, ratio: float, nfilt: float, out_limit=math.inf,
             on_measurement: bool = True) -> PIDGains:
    """PID on plant G with gain crossover wc and phase margin pm (the integral zero at wc/ratio, none if
    ratio is 0; the derivative filtered at nfilt wc): kp and kd solve |L| = 1, arg L = -180 + pm at wc."""
    Gw = _freq(G, wc)
    tau = 1.0 / (nfilt * wc)
    wi = wc / ratio if ratio else 0.0
    s = 1j * wc

    def C(kp, kd):
        return kp * (1.0 + (wi / s if wi else 0.0)) + kd * s / (tau * s + 1.0)

    target = -math.pi + math.radians(pm_deg)

    def eqs(z):
        L = C(z[0], z[1]) * Gw
        return [math.log(abs(L)), (math.atan2(L.imag, L.real) - target + math.pi) % (2 * math.pi) - math.pi]

    z0 = [1.0 / abs(Gw), 0.5 / (abs(Gw) * wc)]
    kp, kd = fsolve(eqs, z0, xtol=1e-12)
    if not (kp > 0 and kd >= 0) or max(abs(v) for v in eqs((kp, kd))) > 1e-6:
        raise ValueError(f"PID tuning failed at w_c = {wc} rad/s, PM {pm_deg:g} deg (kp {kp:.3g}, kd {kd:.3g})")
    return PIDGains(kp=float(kp), ki=float(kp * wi), kd=float(kd), tau_d=tau,
                    out_min=-out_limit, out_max=out_limit, kaw=2.0 * wc if wi else 0.0,
                    derivative_on_measurement=on_measurement)


def tune_pi(G, wc: float, pm_deg: float, out_limit=math.inf) -> PIDGains:
    """PI kp (1 + w_i/s) on plant G with gain crossover wc and phase margin pm_deg.

    The PI's phase at wc is -atan(w_i/wc), so the target fixes the integral zero:
    atan(w_i/wc) = 180 deg - pm + arg G(j wc); it must lie in [0, 90) deg (a PI only lags)."""
    Gw = _freq(G, wc)
    lag = math.pi - math.radians(pm_deg) + math.atan2(Gw.imag, Gw.real)
    lag = (lag + math.pi) % (2 * math.pi) - math.pi
    if not 0.0 <= lag < math.radians(89.0):
        phase = math.degrees(math.atan2(Gw.imag, Gw.real))
        raise ValueError(f"PI tuning at w_c = {wc} rad/s: a phase margin of {pm_deg:g} deg needs "
                         f"{math.degrees(lag):.1f} deg of PI phase lag (plant phase {phase:.1f} deg); "
                         f"reachable: {180 + phase - 89:.1f} to {180 + phase:.1f} deg")
    wi = wc * math.tan(lag)
    kp = 1.0 / abs((1.0 + wi / (1j * wc)) * Gw)
    return PIDGains(kp=float(kp), ki=float(kp * wi), kd=0.0, tau_d=0.0, out_min=-out_limit,
                    out_max=out_limit, kaw=2.0 * wc if wi else 0.0, derivative_on_measurement=True)


def tune_baseline(model: HoverModel, spec=BASELINE_SPEC, design: HoverModel | None = None) -> BaselineGains:
    """Baseline gains; ``model`` is the controller's (allocation) model, ``design`` the plant model the
    loops are shaped on (default: ``model``)."""
    design = model if design is None else design
    act = actuator_tf(model)
    s = control.tf("s")
    g = model.gravity
    out = {}
    chan = {k: rate_channel(model, design, k) for k in ("p", "q", "r")}
    for loop, state in (("roll", "p"), ("pitch", "q"), ("yaw", "r")):
        G = act * chan[state] / s
        wc, pm, ratio, nf = spec[loop]
        out[loop] = tune_pid(G, wc, pm, ratio, nf)
    wc, pm, ratio, nf = spec["heave"]
    # heave and position: the derivative acts on the error rate (velocity feed-forward in trajectories)
    out["heave"] = tune_pid(act / (s * (s - _diag(design, "w"))), wc, pm, ratio, nf, on_measurement=False)
    # horizontal: a_ref -> theta_ref = -a/g -> closed pitch loop -> u' = -g theta + X_u u
    r = out["pitch"]
    Gp = act * chan["q"] / s
    C = r.kp + r.kd * s / (r.tau_d * s + 1)
    # attitude loop with derivative on the measured rate: theta/theta_ref = kp G / (1 + C G)
    T = control.minreal(r.kp * Gp / (1 + C * Gp), verbose=False)
    Gh = T / (s * (s - _diag(design, "u")))
    wc, pm, ratio, nf = spec["horizontal"]
    amax = g * math.tan(0.35)
    out["horizontal"] = tune_pid(Gh, wc, pm, ratio, nf, out_limit=amax, on_measurement=False)
    crossover = {k: v[0] for k, v in spec.items()}
    return BaselineGains(horizontal=out["horizontal"], heave=out["heave"], yaw=out["yaw"], roll=out["roll"],
                         pitch=out["pitch"], max_tilt=0.35, crossover=crossover)


def tune_nonlinear(model: HoverModel, spec=NONLINEAR_SPEC, design: HoverModel | None = None) -> NonlinearGains:
    """Nonlinear controller's gains; ``model`` and ``design`` as in ``tune_baseline``."""
    design = model if design is None else design
    act = actuator_tf(model)
    s = control.tf("s")
    rates = {}
    chan = {k: rate_channel(model, design, k) for k in ("p", "q", "r")}
    for loop, state in (("rate_rp", "p"), ("rate_yaw", "r")):
        wc, pm = spec[loop]
        rates[loop] = tune_pi(act * chan[state], wc, pm)
    # velocity loops around the closed attitude loop (horizontal) / directly (vertical)
    rg = rates["rate_rp"]
    katt = spec["att_rp"]
    Gr = act * chan["q"]
    Cr = rg.kp + rg.ki / s
    Trate = control.minreal(Cr * Gr / (1 + Cr * Gr), verbose=False)      # w / w_d
    Tatt = control.minreal(katt * Trate / s / (1 + katt * Trate / s), verbose=False)  # angle / angle_ref
    Gv = Tatt / (s - _diag(design, "u"))                                   # a_ref -> velocity
    wc, pm = spec["vel_horizontal"]
    vh = tune_pi(Gv, wc, pm, out_limit=model.gravity * math.tan(0.45))
    wc, pm = spec["vel_vertical"]
    vv = tune_pi(act / (s - _diag(design, "w")), wc, pm, out_limit=0.5 * model.gravity)
    crossover = {"rate_rp": spec["rate_rp"][0], "rate_yaw": spec["rate_yaw"][0],
                 "vel_horizontal": spec["vel_horizontal"][0], "vel_vertical": spec["vel_vertical"][0]}
    return NonlinearGains(
        kp_horizontal=spec["pos_horizontal"], kp_vertical=spec["pos_vertical"],
        vel_horizontal=vh, vel_vertical=vv, k_att_rp=katt, k_att_yaw=spec["att_yaw"],
        rate_rp=rates["rate_rp"], rate_yaw=rates["rate_yaw"], crossover=crossover,
    )
