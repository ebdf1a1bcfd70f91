"""Linear closed loops of both controllers about hover, for tuning and margins.

Plant for analysis: the shipped hover model (9 states, quasi-steady rotor; or any model file with more
states, e.g. the 13-state one with flapping) plus position states (n, e, d with n' = u, e' = v, d' = w at
hover, heading north), a first-order servo lag on each input (the model's servo bandwidth) and the
computational delay of one control sample (first-order Pade).  Controllers are represented by the
continuous-time form of their PID blocks (``PIDGains.transfer_function``), linearised about hover:
small-angle attitude references (phi_ref = a_e / g, theta_ref = -a_n / g), quaternion error ~ half the
Euler-angle error (so w_d = K_p,R (angle_ref - angle)), allocation by its (linear) mixing matrices.

Loop-break points (the margins are those of L = -G(X_in -> X) with that one connection opened and all the
others closed; the MIMO loop is broken at the four plant inputs):
  heave, roll, pitch, yaw: the plant inputs theta_s0, theta_lc, theta_ls, theta_a0 (after mixing: the
      allocation couples channels, so each break is at a swashplate input);
  north, east: the horizontal acceleration demands of the position loop (outer loop).
"""

from __future__ import annotations

import control
import numpy as np

from ...hover_model import HoverModel
from ..allocation import Allocator
from ..gains import BaselineGains, NonlinearGains

CONTROL_RATE = 500.0  # Hz
PLANT_INPUTS = ("th0", "th1", "th2", "th3")  # theta_s0, theta_lc, theta_ls, theta_a0
BREAKS = {"heave": "c0", "roll": "c1", "pitch": "c2", "yaw": "c3", "north": "an", "east": "ae"}
Y = ("n", "e", "d", "u", "v", "w", "phi", "theta", "psi", "p", "q", "r")


def plant_system(model: HoverModel, A=None, B=None, states=None, delay: float = 1.0 / CONTROL_RATE,
                 servo: bool = True) -> control.StateSpace:
    """Augmented plant: inputs th0..th3 (commanded swashplate inputs), outputs Y (+ extra states)."""
    A = model.A if A is None else np.asarray(A)
    B = model.B if B is None else np.asarray(B)
    states = list(model.states if states is None else states)
    n = A.shape[0]
    iu, iv, iw = states.index("u"), states.index("v"), states.index("w")
    Aa = np.zeros((n + 3, n + 3))
    Aa[3:, 3:] = A
    Aa[0, 3 + iu] = Aa[1, 3 + iv] = Aa[2, 3 + iw] = 1.0
    Ba = np.vstack([np.zeros((3, B.shape[1])), B])
    order = [0, 1, 2] + [3 + states.index(s) for s in Y[3:]]
    rest = [i for i in range(n + 3) if i not in order]
    Ca = np.eye(n + 3)[order + rest]
    names = list(Y) + [states[i - 3] for i in rest]
    core = control.ss(Aa, Ba, Ca, np.zeros((n + 3, 4)), inputs=[f"x{i}" for i in range(4)],
                      outputs=names, name="plant")
    blocks = [core]
    for i in range(4):
        sys = control.tf([1.0], [1.0])
        if servo:
            ws = model.servo_bandwidth
            sys = sys * control.tf([ws], [1.0, ws])
        if delay > 0:
            num, den = control.pade(delay, 1)
            sys = sys * control.tf(num, den)
        blocks.append(control.ss(sys, inputs=[f"th{i}"], outputs=[f"x{i}"], name=f"act{i}"))
    return control.interconnect(blocks, inplist=list(PLANT_INPUTS), outlist=names, inputs=list(PLANT_INPUTS),
                                outputs=names, name="P")


def _pid_ss(tf: control.TransferFunction, inputs, outputs, name):
    return control.ss(tf, inputs=inputs, outputs=outputs, name=name)


def _tf(num, den=(1.0,)):
    return control.tf(list(num), list(den))


def _deriv_path(g) -> control.TransferFunction:
    """Derivative action on a measured rate: kd / (tau_d s + 1)."""
    return _tf([g.kd], [g.tau_d, 1.0]) if g.tau_d > 0 else _tf([g.kd])


def _pi(g) -> control.TransferFunction:
    return _tf([g.kp, g.ki], [1.0, 0.0]) if g.ki != 0 else _tf([g.kp])


def _mix_block(model: HoverModel) -> control.StateSpace:
    """[dh, dr, dp, dy] (accelerations) -> commanded inputs c0..c3 through the allocation matrices."""
    al = Allocator(model)
    I = model.inertia
    K = np.zeros((4, 4))
    # [s0, a0] = M_col^-1 [m dh, Izz dy];  [lc, ls] = M_cyc^-1 [Ixx dr, Iyy dp]
    K[[0, 3], 0] = al.M_col_inv[:, 0] * model.mass
    K[[0, 3], 3] = al.M_col_inv[:, 1] * I[2]
    K[[1, 2], 1] = al.M_cyc_inv[:, 0] * I[0]
    K[[1, 2], 2] = al.M_cyc_inv[:, 1] * I[1]
    return control.ss(np.zeros((0, 0)), np.zeros((0, 4)), np.zeros((4, 0)), K,
                      inputs=["dh", "dr", "dp", "dy"], outputs=["c0", "c1", "c2", "c3"], name="mix")


def controller_blocks(model: HoverModel, name: str, gains) -> list:
    """Linearised controller as python-control blocks with named signals (see module doc)."""
    g0 = model.gravity
    blocks = []
    if name == "baseline":
        assert isinstance(gains, BaselineGains)
        h, hv, y, r, p = gains.horizontal, gains.heave, gains.yaw, gains.roll, gains.pitch
        # a_n = -(kp + ki/s) n - kd/(tau s+1) u_n  (error = 0 - n, error rate = 0 - velocity)
        for pos, vel, out in (("n", "u", "an"), ("e", "v", "ae")):
            blocks.append(_pid_ss(control.tf([[(-_pi(h)).num[0][0], (-_deriv_path(h)).num[0][0]]],
                                             [[_pi(h).den[0][0], _deriv_path(h).den[0][0]]]),
                                  [pos, vel], [out], f"pos_{pos}"))
        # roll: dr = kp (ae_in/g - phi) - kd/(tau s + 1) p ; pitch with theta_ref = -an_in/g
        for ref, sign, ang, rate, out, gg in (("ae_in", 1.0, "phi", "p", "dr", r),
                                              ("an_in", -1.0, "theta", "q", "dp", p)):
            pi = _pi(gg)  # (kp + ki/s) on the angle error: the controller's PID integrates it when ki != 0
            tfm = control.tf([[(pi.num[0][0] * sign / g0).tolist(), (-pi.num[0][0]).tolist(),
                               (-_deriv_path(gg)).num[0][0]]],
                             [[pi.den[0][0].tolist(), pi.den[0][0].tolist(), _deriv_path(gg).den[0][0]]])
            blocks.append(_pid_ss(tfm, [ref, ang, rate], [out], f"att_{ang}"))
        # heave: dh = (kp + ki/s)(-h) + kd/(tau s+1)(-hdot), h = -d, hdot = -w
        blocks.append(_pid_ss(control.tf([[_pi(hv).num[0][0], _deriv_path(hv).num[0][0]]],
                                         [[_pi(hv).den[0][0], _deriv_path(hv).den[0][0]]]),
                              ["d", "w"], ["dh"], "heave"))
        # yaw: dy = -(kp + ki/s) psi - kd/(tau s+1) r
        blocks.append(_pid_ss(control.tf([[(-_pi(y)).num[0][0], (-_deriv_path(y)).num[0][0]]],
                                         [[_pi(y).den[0][0], _deriv_path(y).den[0][0]]]),
                              ["psi", "r"], ["dy"], "yaw"))
    elif name == "nonlinear":
        assert isinstance(gains, NonlinearGains)
        vh, vv = gains.vel_horizontal, gains.vel_vertical
        # a = PI_v(v_ref - v), v_ref = -kp x:  a = -PI_v (kp x + v)
        for pos, vel, out, kp, pi in (("n", "u", "an", gains.kp_horizontal, vh),
                                      ("e", "v", "ae", gains.kp_horizontal, vh)):
            tfp = -_pi(pi)
            blocks.append(_pid_ss(control.tf([[(tfp.num[0][0] * kp).tolist(), tfp.num[0][0].tolist()]],
                                             [[tfp.den[0][0].tolist(), tfp.den[0][0].tolist()]]),
                                  [pos, vel], [out], f"pos_{pos}"))
        # vertical: a_down = -PI(kp d + w); dh (up) = -a_down
        tfp = _pi(vv)
        blocks.append(_pid_ss(control.tf([[(tfp.num[0][0] * gains.kp_vertical).tolist(), tfp.num[0][0].tolist()]],
                                         [[tfp.den[0][0].tolist(), tfp.den[0][0].tolist()]]),
                              ["d", "w"], ["dh"], "heave"))
        # attitude + rate: w_d = K (ref - angle); alpha = PI_R (w_d - w) - D_R w
        for ref, sign, ang, rate, out, katt, rg in (
            ("ae_in", 1.0, "phi", "p", "dr", gains.k_att_rp, gains.rate_rp),
            ("an_in", -1.0, "theta", "q", "dp", gains.k_att_rp, gains.rate_rp),
            (None, 0.0, "psi", "r", "dy", gains.k_att_yaw, gains.rate_yaw),
        ):
            pi = _pi(rg)
            d = _deriv_path(rg) * _tf([1.0, 0.0]) if rg.kd else _tf([0.0])  # D on measured rate: kd s/(tau s+1)
            nums = []
            dens = []
            inputs = []
            if ref is not None:
                t_ref = pi * (sign * katt / g0)
                nums.append(t_ref.num[0][0].tolist())
                dens.append(t_ref.den[0][0].tolist())
                inputs.append(ref)
            t_ang = -pi * katt
            t_rate = -(pi + d)
            for t in (t_ang, t_rate):
                nums.append(t.num[0][0].tolist())
                dens.append(t.den[0][0].tolist())
            inputs += [ang, rate]
            blocks.append(_pid_ss(control.tf([nums], [dens]), inputs, [out], f"att_{ang}"))
    else:
        raise ValueError(f"unknown controller {name!r}")
    blocks.append(_mix_block(model))
    return blocks


def _connector(src: str, dst: str):
    return control.ss(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.eye(1),
                      inputs=[src], outputs=[dst], name=f"link_{src}")


def loop_system(model: HoverModel, name: str, gains, plant=None, open_at=()) -> control.StateSpace:
    """Interconnection with the connections in ``open_at`` (signal names like 'c1', 'an') opened.

    Inputs: '<sig>_in' for each opened signal; outputs: '<sig>' for each opened signal."""
    plant = plant_system(model) if plant is None else plant
    blocks = [plant, *controller_blocks(model, name, gains)]
    links = {"c0": "th0", "c1": "th1", "c2": "th2", "c3": "th3", "an": "an_in", "ae": "ae_in"}
    inplist, outlist = [], []
    for src, dst in links.items():
        if src in open_at:
            inplist.append(dst)
            outlist.append(src)
        else:
            blocks.append(_connector(src, dst))
    return control.interconnect(blocks, inplist=inplist, outlist=outlist, inputs=inplist, outputs=outlist,
                                check_unused=False)


def loop_transfer(model: HoverModel, name: str, gains, loop: str, plant=None) -> control.StateSpace:
    """SISO loop transfer L (negative-feedback convention) broken at one loop (see BREAKS)."""
    sig = BREAKS[loop]
    G = loop_system(model, name, gains, plant, open_at=(sig,))
    return control.ss(G.A, G.B, -G.C, -G.D)


def mimo_input_loop(model: HoverModel, name: str, gains, plant=None) -> control.StateSpace:
    """4x4 loop transfer at the plant input (all four swashplate inputs broken at once)."""
    G = loop_system(model, name, gains, plant, open_at=("c0", "c1", "c2", "c3"))
    return control.ss(G.A, G.B, -G.C, -G.D)


def closed_loop_poles(model: HoverModel, name: str, gains, plant=None) -> np.ndarray:
    G = loop_system(model, name, gains, plant)
    return np.linalg.eigvals(G.A) if G.A.size else np.array([])
