"""Nonlinear controller (thesis eq. 14 and the control law under it), in NED/FRD.

Thesis eq. 14 writes gravity along -e3 and thrust along +R e3 (e3 up).  Here, in NED with FRD, gravity is
+g e3 and the thrust acts along -R e3 (e3 = down).  The law, converted once:

  position:  v_ref = sat(k_p,x (x_d - x)) + v_d                      (proportional, speed-limited)
             a_c   = sat(PI_v(v_ref - v)) + a_d                      (saturated PI, back-calculation and
                                                                       conditional integration: the
                                                                       conditional integrator of
                                                                       Seshagiri & Khalil)
             f_c   = m (a_c - g e3)                                   (desired force; hover: -m g e3, up)
  thrust:    T_c   = -f_c . (R e3)  (projection of the desired force on the current thrust axis; the thesis
             uses ||f_c||, which equals it once the attitude has converged and avoids climbing while the
             vehicle is still tilting)
  attitude:  b_p3 = -f_c / ||f_c|| (desired body z, down), b_d1 = (cos psi_d, sin psi_d, 0),
             b_p2 = (b_p3 x b_d1) / ||b_p3 x b_d1||, R_p = [b_p2 x b_p3, b_p2, b_p3]
             q_e  = q^-1 (x) q_p (error from the body to the desired attitude, body axes)
             w_d  = 2 K_p,R sgn(q_e0) q_ev                             (shorter rotation)
  rates:     alpha = PI_R(w_d - w) - D_R w,  tau_c = J alpha + w x J w
  allocation (eq. 15): [T_c - T_hover, tau_c] -> theta_s0, theta_a0, theta_lc, theta_ls.
The horizontal acceleration demand is limited so that the tilt stays below ``max_tilt``.

Anti-windup: the velocity PIs have their own output limits and back-calculation; the tilt limit feeds the
delivered acceleration back to them; the rate integrators keep their value when their allocation channel
saturates, and the vertical velocity integrator stops moving further into a saturated collective.

The per-step arithmetic runs compiled (``kernels.nonlinear_step``); ``reference.ReferenceNonlinear`` is the
same law in plain Python, the specification the tests hold the kernel to.
"""

from __future__ import annotations

import math

import numpy as np

from ..hover_model import HoverModel
from . import kernels as k
from .allocation import Allocator
from .base import Command, Controller, ControllerError, Setpoint, VehicleState
from .gains import NonlinearGains
from .reference import cross3, dcm_to_quat, desired_attitude, quat_mul  # noqa: F401  (public helpers)


class NonlinearController(Controller):
    name = "nonlinear"
    # anti-windup of the vertical velocity integrator against the collective limit (conditional
    # integration, as the rate loops have against theirs); False only to show the windup it prevents.
    # Read when the gains are set (construction).
    vertical_hold = True

    def __init__(self, model: HoverModel, gains: NonlinearGains | None = None):
        super().__init__(model)
        if gains is None:
            from .tuning_defaults import nonlinear_gains

            gains = nonlinear_gains(model.vehicle)
        self.alloc = Allocator(model)
        self._A = self.alloc.consts
        self._info = np.zeros(k.NNLI)
        self.gains = gains

    @property
    def gains(self) -> NonlinearGains:
        return self._gains

    @gains.setter
    def gains(self, g: NonlinearGains) -> None:
        """Set the gains (packs the kernel's arrays) and reset the controller's state."""
        for name in ("vel_horizontal", "vel_vertical"):
            if getattr(g, name).kd != 0.0:
                raise ControllerError(f"{name}: the velocity loops are PI (the margins tool models them so); "
                                      "kd must be 0")
        m = self.model
        c = np.zeros(k.NNL)
        c[k.NL_MASS], c[k.NL_GRAV] = m.mass, m.gravity
        c[k.NL_JX], c[k.NL_JY], c[k.NL_JZ] = np.asarray(m.inertia, dtype=float)
        c[k.NL_THOVER] = m.mass * m.gravity
        c[k.NL_KPH], c[k.NL_KPV] = g.kp_horizontal, g.kp_vertical
        c[k.NL_KATT_RP], c[k.NL_KATT_YAW] = g.k_att_rp, g.k_att_yaw
        c[k.NL_VMAX_H], c[k.NL_VMAX_V] = g.max_speed_horizontal, g.max_speed_vertical
        c[k.NL_TAN_TILT] = math.tan(g.max_tilt)
        c[k.NL_VHOLD] = float(bool(self.vertical_hold))
        self._gains = g
        self._C = c
        self._G = k.pid_rows([g.vel_horizontal, g.vel_horizontal, g.vel_vertical,
                              g.rate_rp, g.rate_rp, g.rate_yaw])
        self._S = np.zeros((6, k.NS))

    def reset(self) -> None:
        self._S.fill(0.0)

    def step(self, state: VehicleState, sp: Setpoint, dt: float) -> Command:
        u = np.empty(4)
        sat = np.empty(4, dtype=np.bool_)
        if k.nonlinear_step(state.position, state.velocity, state.quaternion, state.rates, sp.position,
                            sp.velocity, sp.acceleration, float(sp.yaw), float(dt), self._C, self._A, self._G, self._S,
                            u, sat, self._info):
            raise ControllerError(f"nonlinear controller: non-finite state or setpoint, or bad dt ({dt!r})")
        return Command(u, sat, {})        # (positional, the info dict given: the fastest construction)

    def last_info(self) -> dict:
        i = self._info.copy()
        return {"v_ref": i[k.NLI_VREF:k.NLI_VREF + 3], "a_c": i[k.NLI_AC:k.NLI_AC + 3],
                "thrust": float(i[k.NLI_THRUST]), "w_d": i[k.NLI_WD:k.NLI_WD + 3], "q_e": i[k.NLI_QE:k.NLI_QE + 4],
                "demand": i[k.NLI_DEMAND:k.NLI_DEMAND + 4], "achieved": i[k.NLI_ACHIEVED:k.NLI_ACHIEVED + 4]}
