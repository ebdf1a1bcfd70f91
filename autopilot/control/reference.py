"""Pure-Python reference implementations of both controllers (the specification of the compiled ones).

``nonlinear.NonlinearController`` and ``baseline.BaselineController`` run the same arithmetic in numba kernels
(``kernels.py``); these classes are the readable form of it, built from the ``PID`` blocks and the
``Allocator``, and ``tests/test_controller_kernels.py`` checks that both give the same commands to 1e-12
over random states and whole flights.  Change a control law here first, then in the kernel.  The laws
themselves are documented in ``nonlinear.py`` and ``baseline.py``.
"""

from __future__ import annotations

import math

import numpy as np

from ..hover_model import HoverModel
from .allocation import Allocator
from .base import Command, Controller, Setpoint, VehicleState, wrap_pi
from .gains import BaselineGains, NonlinearGains
from .pid import PID


def quat_mul(a, b) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def dcm_to_quat(R) -> np.ndarray:
    """Rotation matrix (body->world) to a unit quaternion (w, x, y, z), w >= 0 (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array([(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s])
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array([(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s])
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array([(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s])
    q /= math.sqrt(float(q @ q))
    return q if q[0] >= 0 else -q


def cross3(a, b) -> np.ndarray:
    """3-vector cross product (numpy.cross costs ~40 us per call on such small vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _norm3(a) -> float:
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def desired_attitude(f_c: np.ndarray, yaw_d: float) -> np.ndarray:
    """R_p from the desired force (NED) and heading: body z along -f_c, body x toward the heading."""
    b3 = -f_c / _norm3(f_c)
    b1d = np.array([math.cos(yaw_d), math.sin(yaw_d), 0.0])
    b2 = cross3(b3, b1d)
    n2 = _norm3(b2)
    if n2 < 1e-6:  # thrust axis along the heading: keep any orthogonal axis
        b2 = cross3(b3, np.array([0.0, 1.0, 0.0]))
        n2 = _norm3(b2)
    b2 /= n2
    b1 = cross3(b2, b3)
    return np.column_stack([b1, b2, b3])


class ReferenceNonlinear(Controller):
    name = "nonlinear"
    # anti-windup of the vertical velocity integrator against the collective limit (conditional
    # integration, as the rate loops have against theirs); False only to show the windup it prevents
    vertical_hold = True

    def __init__(self, model: HoverModel, gains: NonlinearGains | None = None):
        super().__init__(model)
        if gains is None:
            from .tuning_defaults import nonlinear_gains

            gains = nonlinear_gains(model.vehicle)
        self.gains = gains
        self.alloc = Allocator(model)
        self.thrust_hover = model.mass * model.gravity
        self.J = np.asarray(model.inertia, dtype=float)
        self.reset()

    def reset(self) -> None:
        g = self.gains
        self.pid_v = [PID(g.vel_horizontal), PID(g.vel_horizontal), PID(g.vel_vertical)]
        self.pid_w = [PID(g.rate_rp), PID(g.rate_rp), PID(g.rate_yaw)]

    def _rate_pid(self, i: int, error: float, rate: float, dt: float) -> float:
        pid = self.pid_w[i]
        if pid.gains.derivative_on_measurement:
            return pid.step(error, dt, measurement=rate)
        return pid.step(error, dt)

    def step(self, state: VehicleState, sp: Setpoint, dt: float) -> Command:
        g = self.gains
        m = self.model
        grav = m.gravity
        pos, vel = state.position, state.velocity
        # --- position -> velocity reference (speed-limited)
        ep = sp.position - pos
        v_ref = np.array([g.kp_horizontal * ep[0], g.kp_horizontal * ep[1], g.kp_vertical * ep[2]])
        vh = math.hypot(v_ref[0], v_ref[1])
        if vh > g.max_speed_horizontal:
            v_ref[:2] *= g.max_speed_horizontal / vh
        v_ref[2] = min(max(v_ref[2], -g.max_speed_vertical), g.max_speed_vertical)
        v_ref = v_ref + sp.velocity
        # --- saturated PI on velocity -> acceleration command
        ev = v_ref - vel
        held_vz = self.pid_v[2].i_term
        a_c = np.array([self.pid_v[i].step(ev[i], dt, feedforward=sp.acceleration[i]) for i in range(3)])
        # tilt limit: |a_h| <= (g - a_z) tan(max_tilt); scale the horizontal PIs' outputs together
        a_h_max = max(grav - a_c[2], 0.2 * grav) * math.tan(g.max_tilt)
        ah = math.hypot(a_c[0], a_c[1])
        if ah > a_h_max:
            scale = a_h_max / ah
            for i in range(2):
                self.pid_v[i].limit_output(a_c[i] * scale)
            a_c[:2] *= scale
        f_c = m.mass * (a_c - np.array([0.0, 0.0, grav]))
        if f_c[2] > -0.1 * m.mass * grav:  # never ask for less than 10 % of hover thrust upward
            f_c[2] = -0.1 * m.mass * grav
        R = state.dcm()
        thrust = float(-f_c @ R[:, 2])
        # --- attitude: quaternion error -> rate reference
        R_p = desired_attitude(f_c, sp.yaw)
        q_p = dcm_to_quat(R_p)
        qc = state.quaternion
        q_e = quat_mul(np.array([qc[0], -qc[1], -qc[2], -qc[3]]), q_p)
        sgn = 1.0 if q_e[0] >= 0 else -1.0
        w_d = 2.0 * sgn * q_e[1:] * np.array([g.k_att_rp, g.k_att_rp, g.k_att_yaw])
        # --- rate PID: the derivative acts on the measured rate w (D_R w above), differenced and filtered
        # by the block: kd s/(tau_d s + 1) w in the linear model (design/loops.py), its backward-Euler
        # discretisation here
        w = state.rates
        held = [pid.i_term for pid in self.pid_w]
        alpha = np.array([self._rate_pid(i, w_d[i] - w[i], w[i], dt) for i in range(3)])
        tau = self.J * alpha + cross3(w, self.J * w)
        al = self.alloc.allocate(thrust - self.thrust_hover, tau[0], tau[1], tau[2])
        sat = al.saturated
        for i, ch in ((0, 1), (1, 2), (2, 3)):
            if sat[ch]:
                self.pid_w[i].hold_integrator(held[i])
        if sat[0] and self.vertical_hold:
            # collective at a limit: keep the vertical velocity integrator from moving further into it
            # (at the upper limit the thrust asked for is too high: a_c,z too negative, NED)
            upper = al.u[0] > 0.5 * (self.alloc.cmin + self.alloc.cmax)
            di = self.pid_v[2].i_term - held_vz
            if (upper and di < 0.0) or (not upper and di > 0.0):
                self.pid_v[2].hold_integrator(held_vz)
        self._info = {"v_ref": v_ref, "a_c": a_c, "thrust": thrust, "w_d": w_d, "q_e": q_e,
                      "demand": al.demand, "achieved": al.achieved}
        return Command(u=al.u, saturated=sat)

    def last_info(self) -> dict:
        return dict(self._info)


class ReferenceBaseline(Controller):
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

