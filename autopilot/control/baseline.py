"""Baseline controller: the Ingenuity-style cascade of thesis Fig. 4 (Grip et al. 2018).

* heave: PID on altitude -> vertical acceleration demand -> thrust increment m * a (no tilt
  compensation: the baseline is a linear design about hover);
* yaw: PID on heading (wrapped) with the derivative on the measured yaw rate;
* roll, pitch: PD on the Euler angles with the derivative on the measured body rates;
* horizontal position: PID in the local ground frame (NED) producing horizontal acceleration demands,
  rotated by the yaw angle into the heading frame and turned into roll/pitch references
  (theta_ref = -a_x / g, phi_ref = a_y / g, small-angle), limited to ``max_tilt``.
Mixing through the allocation of eq. 12-13.  Anti-windup: an integrator whose channel saturated in the
allocation keeps the value it had before the step (conditional integration), on top of each PID's own
output limits and back-calculation; the outer integrators also integrate only inside an error band
around the setpoint (``band_*`` of the gains), so that a step's transient is not stored in them.
"""

from __future__ import annotations

import math

from ..hover_model import HoverModel
from .allocation import Allocator
from .base import Command, Controller, Setpoint, VehicleState, wrap_pi
from .gains import BaselineGains
from .pid import PID


class BaselineController(Controller):
    name = "baseline"

    def __init__(self, model: HoverModel, gains: BaselineGains | None = None):
        super().__init__(model)
        if gains is None:
            from .tuning_defaults import baseline_gains

            gains = baseline_gains(model.vehicle)
        self.gains = gains
        self.alloc = Allocator(model)
        self.reset()

    def reset(self) -> None:
        g = self.gains
        self.pid_n = PID(g.horizontal)
        self.pid_e = PID(g.horizontal)
        self.pid_h = PID(g.heave)
        self.pid_y = PID(g.yaw)
        self.pid_r = PID(g.roll)
        self.pid_p = PID(g.pitch)

    def step(self, state: VehicleState, sp: Setpoint, dt: float) -> Command:
        m = self.model
        roll, pitch, yaw = state.euler()
        pos, vel = state.position, state.velocity
        p, q, r = state.rates
        held = [pid.i_term for pid in (self.pid_n, self.pid_e, self.pid_h, self.pid_y)]
        # outer loop: horizontal position in the ground frame
        a_n = self.pid_n.step(sp.position[0] - pos[0], dt, error_rate=sp.velocity[0] - vel[0],
                              feedforward=sp.acceleration[0])
        a_e = self.pid_e.step(sp.position[1] - pos[1], dt, error_rate=sp.velocity[1] - vel[1],
                              feedforward=sp.acceleration[1])
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_x = cy * a_n + sy * a_e
        a_y = -sy * a_n + cy * a_e
        g = m.gravity
        tmax = self.gains.max_tilt
        theta_ref = min(max(-a_x / g, -tmax), tmax)
        phi_ref = min(max(a_y / g, -tmax), tmax)
        # inner loops
        d_r = self.pid_r.step(phi_ref - roll, dt, measurement_rate=p)
        d_p = self.pid_p.step(theta_ref - pitch, dt, measurement_rate=q)
        h, hdot = -pos[2], -vel[2]
        d_h = self.pid_h.step(sp.position[2] * -1.0 - h, dt, error_rate=-sp.velocity[2] - hdot,
                              feedforward=-sp.acceleration[2])
        d_y = self.pid_y.step(wrap_pi(sp.yaw - yaw), dt, measurement_rate=r)
        I = m.inertia
        al = self.alloc.allocate(m.mass * d_h, I[0] * d_r, I[1] * d_p, I[2] * d_y)
        sat = al.saturated
        gg = self.gains
        en, ee = sp.position[0] - pos[0], sp.position[1] - pos[1]
        outside_h = math.hypot(en, ee) > gg.band_horizontal
        # conditional integration: against allocation limits and outside the error bands
        for pid, hold, flag in (
            (self.pid_h, held[2], sat[0] or abs(sp.position[2] - pos[2]) > gg.band_heave),
            (self.pid_y, held[3], sat[3] or abs(wrap_pi(sp.yaw - yaw)) > gg.band_yaw),
            (self.pid_n, held[0], sat[1] or sat[2] or outside_h),
            (self.pid_e, held[1], sat[1] or sat[2] or outside_h),
        ):
            if flag:
                pid.hold_integrator(hold)
        self._info = {"phi_ref": phi_ref, "theta_ref": theta_ref, "accel_ref_ne": (a_n, a_e),
                      "demand": al.demand, "achieved": al.achieved}
        return Command(u=al.u, saturated=sat)

    def last_info(self) -> dict:
        return dict(self._info)

