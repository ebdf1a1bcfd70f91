"""Compiled per-step arithmetic of the controllers (numba), over float64 arrays.

The control laws are those of ``reference.py`` (pure Python, the specification; ``nonlinear.py`` and
``baseline.py`` document them); here they run as one kernel call per control step, so that the step costs a
few microseconds instead of ~60-120.  Plain Python structure (gains, models, the ``Controller`` interface)
stays in the controller classes, which pack everything the kernels read into arrays once:

* a PID block is a row of a gains matrix ``G`` (columns ``G_*``) and a row of a state matrix ``S``
  (columns ``S_*``); ``pid_step`` is ``pid.PID.step`` line for line (same order of operations);
* the allocation (``allocation.Allocator``) is the constants vector ``A`` (``A_*``); ``allocate`` is
  ``Allocator.allocate``;
* each controller's own constants (mass, inertia, gains that are not PID blocks) are a vector ``C``.

Units and frames as at the controller boundary (``base.py``): NED, FRD body, quaternion (w, x, y, z)
body->NED, SI, radians.  A kernel returns 0, or 1 when an input (state, setpoint, dt) is not finite or dt
is not positive; the caller raises.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..mathk import cross3, dcm_col2, dcm_to_quat, quat_mul, quat_to_euler

# ---- PID gains row (G) and state row (S)
G_KP, G_KI, G_KD, G_TAU, G_OMIN, G_OMAX, G_IMIN, G_IMAX, G_KAW, G_DOM, G_COND = range(11)
NG = 11
S_I, S_D, S_EPREV, S_XPREV, S_HAS_E, S_HAS_X, S_OUT, S_V, S_P = range(9)
NS = 9

# ---- allocation constants (A)
A_MCOL = 0       # 4: M_col^-1 row-major
A_MCYC = 4       # 4: M_cyc^-1 row-major
A_TRIM = 8       # 4: u_trim
A_D = 12         # 16: force/moment derivatives D row-major
A_CMIN, A_CMAX, A_CYC, A_EPS = 28, 29, 30, 31
NA = 32

# ---- nonlinear controller constants (C) and PID rows
NL_MASS, NL_GRAV, NL_JX, NL_JY, NL_JZ, NL_THOVER = range(6)
NL_KPH, NL_KPV, NL_KATT_RP, NL_KATT_YAW, NL_VMAX_H, NL_VMAX_V, NL_TAN_TILT, NL_VHOLD = range(6, 14)
NNL = 14
NL_PID_V, NL_PID_W = 0, 3         # rows 0-2 velocity (N, E, D), 3-5 rates (p, q, r)
# info vector of the nonlinear controller
NLI_VREF, NLI_AC, NLI_THRUST, NLI_WD, NLI_QE, NLI_DEMAND, NLI_ACHIEVED = 0, 3, 6, 7, 10, 14, 18
NNLI = 22

# ---- baseline controller constants (C) and PID rows
BL_MASS, BL_GRAV, BL_IX, BL_IY, BL_IZ, BL_TMAX, BL_BAND_H, BL_BAND_Z, BL_BAND_Y = range(9)
NBL = 9
BL_N, BL_E, BL_H, BL_Y, BL_R, BL_P = range(6)
BLI_PHI_REF, BLI_THETA_REF, BLI_ACC_NE, BLI_DEMAND, BLI_ACHIEVED = 0, 1, 2, 4, 8
NBLI = 12


def pid_rows(gains_list) -> np.ndarray:
    """Gains matrix G (one row per ``PIDGains``)."""
    G = np.zeros((len(gains_list), NG))
    for i, g in enumerate(gains_list):
        G[i] = (g.kp, g.ki, g.kd, g.tau_d, g.out_min, g.out_max, g.i_min, g.i_max, g.kaw,
                float(g.derivative_on_measurement), float(g.conditional_integration))
    return G


@njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


@njit(cache=True)
def pid_step(G, S, i, error, dt, x, has_x, xdot, has_xdot, ff):
    """``PID.step`` of row i: derivative input x (has_x) differenced, or its rate xdot (has_xdot).

    The caller passes the derivative input already signed as the block expects (x = -y on measurement,
    x = e on error)."""
    kd = G[i, G_KD]
    tau = G[i, G_TAU]
    if kd != 0.0:
        if has_xdot:
            dx = xdot * dt
        elif S[i, S_HAS_X] == 0.0:
            dx = 0.0
        else:
            dx = x - S[i, S_XPREV]
        d = (tau * S[i, S_D] + kd * dx) / (tau + dt)
    else:
        d = 0.0
    S[i, S_XPREV] = x
    S[i, S_HAS_X] = 1.0 if has_x else 0.0
    integ = S[i, S_I]
    kaw = G[i, G_KAW]
    if kaw > 0.0:
        integ += -math.expm1(-kaw * dt) * (S[i, S_OUT] - S[i, S_V])
    if S[i, S_HAS_E] == 0.0:
        di = 0.0
    else:
        di = G[i, G_KI] * dt * 0.5 * (error + S[i, S_EPREV])
    p = G[i, G_KP] * error
    omin = G[i, G_OMIN]
    omax = G[i, G_OMAX]
    if G[i, G_COND] != 0.0 and di != 0.0:
        v_try = p + _clip(integ + di, G[i, G_IMIN], G[i, G_IMAX]) + d + ff
        if (v_try > omax and di > 0.0) or (v_try < omin and di < 0.0):
            di = 0.0
    integ = _clip(integ + di, G[i, G_IMIN], G[i, G_IMAX])
    v = p + integ + d + ff
    u = _clip(v, omin, omax)
    S[i, S_I] = integ
    S[i, S_D] = d
    S[i, S_EPREV] = error
    S[i, S_HAS_E] = 1.0
    S[i, S_P] = p
    S[i, S_V] = v
    S[i, S_OUT] = u
    return u


@njit(cache=True)
def hold_integrator(G, S, i, value):
    S[i, S_I] = _clip(value, G[i, G_IMIN], G[i, G_IMAX])


@njit(cache=True)
def allocate(A, dT, L, M, N, u, sat, demand, achieved):
    """``Allocator.allocate``: thrust increment (N, up) and body moments (N m) -> u, saturation flags."""
    demand[0] = dT
    demand[1] = L
    demand[2] = M
    demand[3] = N
    for k in range(4):
        sat[k] = False
    s0 = (A[A_MCOL] * dT + A[A_MCOL + 1] * N) + A[A_TRIM]
    a0 = (A[A_MCOL + 2] * dT + A[A_MCOL + 3] * N) + A[A_TRIM + 3]
    lc = (A[A_MCYC] * L + A[A_MCYC + 1] * M) + A[A_TRIM + 1]
    ls = (A[A_MCYC + 2] * L + A[A_MCYC + 3] * M) + A[A_TRIM + 2]
    lo = A[A_CMIN] + A[A_EPS]
    hi = A[A_CMAX] - A[A_EPS]
    if s0 < lo or s0 > hi:
        sat[0] = True
        s0 = min(max(s0, lo), hi)
    room = min(hi - s0, s0 - lo)
    if abs(a0) > room:
        sat[3] = True
        a0 = (1.0 if a0 > 0.0 else -1.0) * room
    lim = A[A_CYC] - A[A_EPS]
    peak = max(abs(lc), abs(ls))
    if peak > lim:
        f = lim / peak
        lc = lc * f
        ls = ls * f
        sat[1] = True
        sat[2] = True
    u[0] = s0
    u[1] = lc
    u[2] = ls
    u[3] = a0
    for r in range(4):
        acc = 0.0
        for c in range(4):
            acc += A[A_D + 4 * r + c] * (u[c] - A[A_TRIM + c])
        achieved[r] = acc
    return 0


@njit(cache=True)
def _finite(a):
    s = 0.0
    for k in range(a.shape[0]):
        s += a[k] * 0.0
    return s == 0.0


@njit(cache=True)
def nonlinear_step(pos, vel, q, w, sp_pos, sp_vel, sp_acc, yaw_d, dt, C, A, G, S, u, sat, info):
    """One step of the nonlinear controller (``reference.ReferenceNonlinear.step``)."""
    if not (dt > 0.0 and math.isfinite(dt) and math.isfinite(yaw_d) and _finite(pos) and _finite(vel)
            and _finite(q) and _finite(w) and _finite(sp_pos) and _finite(sp_vel) and _finite(sp_acc)):
        return 1
    grav = C[NL_GRAV]
    mass = C[NL_MASS]
    # position -> velocity reference (speed-limited)
    vr0 = C[NL_KPH] * (sp_pos[0] - pos[0])
    vr1 = C[NL_KPH] * (sp_pos[1] - pos[1])
    vr2 = C[NL_KPV] * (sp_pos[2] - pos[2])
    vh = math.hypot(vr0, vr1)
    if vh > C[NL_VMAX_H]:
        f = C[NL_VMAX_H] / vh
        vr0 *= f
        vr1 *= f
    vr2 = min(max(vr2, -C[NL_VMAX_V]), C[NL_VMAX_V])
    vr0 += sp_vel[0]
    vr1 += sp_vel[1]
    vr2 += sp_vel[2]
    info[NLI_VREF] = vr0
    info[NLI_VREF + 1] = vr1
    info[NLI_VREF + 2] = vr2
    # saturated PI on velocity -> acceleration command (no derivative: kd = 0, checked by the caller)
    held_vz = S[NL_PID_V + 2, S_I]
    e0 = vr0 - vel[0]
    e1 = vr1 - vel[1]
    e2 = vr2 - vel[2]
    ac0 = pid_step(G, S, NL_PID_V, e0, dt, e0, G[NL_PID_V, G_DOM] == 0.0, 0.0, False, sp_acc[0])
    ac1 = pid_step(G, S, NL_PID_V + 1, e1, dt, e1, G[NL_PID_V + 1, G_DOM] == 0.0, 0.0, False, sp_acc[1])
    ac2 = pid_step(G, S, NL_PID_V + 2, e2, dt, e2, G[NL_PID_V + 2, G_DOM] == 0.0, 0.0, False, sp_acc[2])
    # tilt limit
    a_h_max = max(grav - ac2, 0.2 * grav) * C[NL_TAN_TILT]
    ah = math.hypot(ac0, ac1)
    if ah > a_h_max:
        scale = a_h_max / ah
        S[NL_PID_V, S_OUT] = ac0 * scale
        S[NL_PID_V + 1, S_OUT] = ac1 * scale
        ac0 *= scale
        ac1 *= scale
    info[NLI_AC] = ac0
    info[NLI_AC + 1] = ac1
    info[NLI_AC + 2] = ac2
    f0 = mass * ac0
    f1 = mass * ac1
    f2 = mass * (ac2 - grav)
    if f2 > -0.1 * mass * grav:
        f2 = -0.1 * mass * grav
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    r02, r12, r22 = dcm_col2(qw, qx, qy, qz)
    thrust = -f0 * r02 + -f1 * r12 + -f2 * r22
    info[NLI_THRUST] = thrust
    # desired attitude: body z along -f_c, body x toward the heading
    nf = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    b30 = -f0 / nf
    b31 = -f1 / nf
    b32 = -f2 / nf
    c1 = math.cos(yaw_d)
    s1 = math.sin(yaw_d)
    b20, b21, b22 = cross3(b30, b31, b32, c1, s1, 0.0)
    n2 = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    if n2 < 1e-6:
        b20, b21, b22 = cross3(b30, b31, b32, 0.0, 1.0, 0.0)
        n2 = math.sqrt(b20 * b20 + b21 * b21 + b22 * b22)
    b20 /= n2
    b21 /= n2
    b22 /= n2
    b10, b11, b12 = cross3(b20, b21, b22, b30, b31, b32)
    # R_p = [b1 b2 b3] (columns: R[r, c] = b_(c+1)[r]) -> quaternion (Shepperd), w >= 0
    pw, px, py, pz = dcm_to_quat(b10, b20, b30, b11, b21, b31, b12, b22, b32)
    # attitude error q^-1 (x) q_p (body axes) -> rate reference
    ew, ex, ey, ez = quat_mul(qw, -qx, -qy, -qz, pw, px, py, pz)
    sgn2 = 2.0 * (1.0 if ew >= 0 else -1.0)
    wd0 = sgn2 * ex * C[NL_KATT_RP]
    wd1 = sgn2 * ey * C[NL_KATT_RP]
    wd2 = sgn2 * ez * C[NL_KATT_YAW]
    info[NLI_WD] = wd0
    info[NLI_WD + 1] = wd1
    info[NLI_WD + 2] = wd2
    info[NLI_QE] = ew
    info[NLI_QE + 1] = ex
    info[NLI_QE + 2] = ey
    info[NLI_QE + 3] = ez
    # rate PID, derivative on the measured rate (x = -w) or, if the gains say so, on the error
    w0, w1, w2 = w[0], w[1], w[2]
    h0 = S[NL_PID_W, S_I]
    h1 = S[NL_PID_W + 1, S_I]
    h2 = S[NL_PID_W + 2, S_I]
    r0 = wd0 - w0
    r1 = wd1 - w1
    r2 = wd2 - w2
    al0 = pid_step(G, S, NL_PID_W, r0, dt, -w0 if G[NL_PID_W, G_DOM] != 0.0 else r0, True, 0.0, False, 0.0)
    al1 = pid_step(G, S, NL_PID_W + 1, r1, dt, -w1 if G[NL_PID_W + 1, G_DOM] != 0.0 else r1, True, 0.0,
                   False, 0.0)
    al2 = pid_step(G, S, NL_PID_W + 2, r2, dt, -w2 if G[NL_PID_W + 2, G_DOM] != 0.0 else r2, True, 0.0,
                   False, 0.0)
    jw0 = C[NL_JX] * w0
    jw1 = C[NL_JY] * w1
    jw2 = C[NL_JZ] * w2
    gx, gy, gz = cross3(w0, w1, w2, jw0, jw1, jw2)      # w x J w
    t0 = C[NL_JX] * al0 + gx
    t1 = C[NL_JY] * al1 + gy
    t2 = C[NL_JZ] * al2 + gz
    allocate(A, thrust - C[NL_THOVER], t0, t1, t2, u, sat, info[NLI_DEMAND:NLI_DEMAND + 4],
             info[NLI_ACHIEVED:NLI_ACHIEVED + 4])
    if sat[1]:
        hold_integrator(G, S, NL_PID_W, h0)
    if sat[2]:
        hold_integrator(G, S, NL_PID_W + 1, h1)
    if sat[3]:
        hold_integrator(G, S, NL_PID_W + 2, h2)
    if sat[0] and C[NL_VHOLD] != 0.0:
        upper = u[0] > 0.5 * (A[A_CMIN] + A[A_CMAX])
        di = S[NL_PID_V + 2, S_I] - held_vz
        if (upper and di < 0.0) or ((not upper) and di > 0.0):
            hold_integrator(G, S, NL_PID_V + 2, held_vz)
    return 0


@njit(cache=True)
def _wrap_pi(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


@njit(cache=True)
def baseline_step(pos, vel, q, w, sp_pos, sp_vel, sp_acc, yaw_sp, dt, C, A, G, S, u, sat, info):
    """One step of the baseline cascade (``reference.ReferenceBaseline.step``)."""
    if not (dt > 0.0 and math.isfinite(dt) and math.isfinite(yaw_sp) and _finite(pos) and _finite(vel)
            and _finite(q) and _finite(w) and _finite(sp_pos) and _finite(sp_vel) and _finite(sp_acc)):
        return 1
    roll, pitch, yaw = quat_to_euler(q[0], q[1], q[2], q[3])
    hn = S[BL_N, S_I]
    he = S[BL_E, S_I]
    hh = S[BL_H, S_I]
    hy = S[BL_Y, S_I]
    # outer loop: horizontal position in the ground frame (derivative on the error rate)
    en = sp_pos[0] - pos[0]
    ee = sp_pos[1] - pos[1]
    a_n = pid_step(G, S, BL_N, en, dt, en, True, sp_vel[0] - vel[0], True, sp_acc[0])
    a_e = pid_step(G, S, BL_E, ee, dt, ee, True, sp_vel[1] - vel[1], True, sp_acc[1])
    cy = math.cos(yaw)
    sy = math.sin(yaw)
    a_x = cy * a_n + sy * a_e
    a_y = -sy * a_n + cy * a_e
    g = C[BL_GRAV]
    tmax = C[BL_TMAX]
    theta_ref = min(max(-a_x / g, -tmax), tmax)
    phi_ref = min(max(a_y / g, -tmax), tmax)
    # inner loops: derivative on the measured rates
    d_r = pid_step(G, S, BL_R, phi_ref - roll, dt, 0.0, False, -w[0], True, 0.0)
    d_p = pid_step(G, S, BL_P, theta_ref - pitch, dt, 0.0, False, -w[1], True, 0.0)
    h = -pos[2]
    hdot = -vel[2]
    eh = sp_pos[2] * -1.0 - h
    d_h = pid_step(G, S, BL_H, eh, dt, eh, True, -sp_vel[2] - hdot, True, -sp_acc[2])
    eyaw = _wrap_pi(yaw_sp - yaw)
    d_y = pid_step(G, S, BL_Y, eyaw, dt, 0.0, False, -w[2], True, 0.0)
    allocate(A, C[BL_MASS] * d_h, C[BL_IX] * d_r, C[BL_IY] * d_p, C[BL_IZ] * d_y, u, sat,
             info[BLI_DEMAND:BLI_DEMAND + 4], info[BLI_ACHIEVED:BLI_ACHIEVED + 4])
    info[BLI_PHI_REF] = phi_ref
    info[BLI_THETA_REF] = theta_ref
    info[BLI_ACC_NE] = a_n
    info[BLI_ACC_NE + 1] = a_e
    # conditional integration: against allocation limits and outside the error bands
    outside_h = math.hypot(en, ee) > C[BL_BAND_H]
    if sat[0] or abs(sp_pos[2] - pos[2]) > C[BL_BAND_Z]:
        hold_integrator(G, S, BL_H, hh)
    if sat[3] or abs(eyaw) > C[BL_BAND_Y]:
        hold_integrator(G, S, BL_Y, hy)
    if sat[1] or sat[2] or outside_h:
        hold_integrator(G, S, BL_N, hn)
        hold_integrator(G, S, BL_E, he)
    return 0
