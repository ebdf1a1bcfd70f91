"""Smooth, speed- and acceleration-limited references for the navigator (plain float arithmetic).

A leg is a straight line from A to B flown with a jerk-limited trapezoid: the speed rises along a minimum-jerk
curve S(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 from 0 to the cruise speed V in T_a = 1.875 V / A_max (the
peak acceleration of that curve is 1.875 V / T_a), cruises, and falls back to 0 the same way, so position,
velocity and acceleration are continuous and zero at both ends; a leg too short to reach V flies a lower
V = sqrt(A_max d / 1.875).  A stop takes the current velocity to zero along the same curve.  Each reference
returns (position NED m, velocity m/s, acceleration m/s^2) as 3-tuples at simulation time t.

These run once per control step on a handful of floats: plain Python arithmetic here costs about what a numba
call's dispatch does, so no kernel.
"""

from __future__ import annotations

import math

SHAPE = 1.875      # peak speed / mean speed of the minimum-jerk curve (= peak accel x T / V)

Vec = tuple[float, float, float]
Sample = tuple[Vec, Vec, Vec]
ZERO: Vec = (0.0, 0.0, 0.0)


def _s(tau: float) -> float:           # speed fraction, 0 -> 1
    return tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))


def _ds(tau: float) -> float:          # dS/dtau
    return tau * tau * (30.0 + tau * (-60.0 + 30.0 * tau))


def _is(tau: float) -> float:          # integral of S from 0 to tau
    t4 = tau * tau * tau * tau
    return t4 * (2.5 + tau * (-3.0 + tau))


class Profile1D:
    """Distance along a path of length ``d`` (>= 0) at time t after the start: (s, ds/dt, d2s/dt2)."""

    def __init__(self, d: float, v_max: float, a_max: float):
        self.d = d = max(0.0, d)
        v = v_max
        ta = SHAPE * v / a_max
        if v * ta > d:                       # too short to reach the cruise speed
            v = math.sqrt(a_max * d / SHAPE)
            ta = SHAPE * v / a_max
        self.v, self.ta = v, ta
        self.tc = (d - v * ta) / v if v > 0 else 0.0
        self.duration = 2.0 * ta + self.tc if d > 0 else 0.0

    def at(self, t: float) -> tuple[float, float, float]:
        if t <= 0.0 or self.d <= 0.0:
            return 0.0, 0.0, 0.0
        if t >= self.duration:
            return self.d, 0.0, 0.0
        v, ta = self.v, self.ta
        if t < ta:
            tau = t / ta
            return v * ta * _is(tau), v * _s(tau), v / ta * _ds(tau)
        if t <= ta + self.tc:
            return 0.5 * v * ta + v * (t - ta), v, 0.0
        tau = (self.duration - t) / ta
        return self.d - v * ta * _is(tau), v * _s(tau), -v / ta * _ds(tau)


class Hold:
    """Stay at a point."""

    def __init__(self, p: Vec):
        self.p = (float(p[0]), float(p[1]), float(p[2]))
        self.end = self.p
        self.t_end = -math.inf

    def at(self, t: float) -> Sample:
        return self.p, ZERO, ZERO


class Leg:
    """A straight leg from ``a`` to ``b`` starting at ``t0`` (at rest at both ends).  The path speed is
    limited so that the horizontal speed stays <= ``v_h``, climb <= ``v_up``, descent <= ``v_dn``."""

    def __init__(self, t0: float, a: Vec, b: Vec, v_h: float, v_up: float, v_dn: float, acc: float):
        self.t0 = t0
        self.a = (float(a[0]), float(a[1]), float(a[2]))
        self.end = self.p = (float(b[0]), float(b[1]), float(b[2]))
        dn, de, dd = self.end[0] - self.a[0], self.end[1] - self.a[1], self.end[2] - self.a[2]
        d = math.sqrt(dn * dn + de * de + dd * dd)
        self.u = (dn / d, de / d, dd / d) if d > 1e-9 else ZERO
        h = math.hypot(self.u[0], self.u[1])
        vz = v_dn if self.u[2] > 0 else v_up
        v = min(v_h / h if h > 1e-9 else math.inf, vz / abs(self.u[2]) if abs(self.u[2]) > 1e-9 else math.inf)
        self.prof = Profile1D(d, v, acc)
        self.t_end = t0 + self.prof.duration

    def at(self, t: float) -> Sample:
        s, v, a = self.prof.at(t - self.t0)
        u, p0 = self.u, self.a
        return ((p0[0] + u[0] * s, p0[1] + u[1] * s, p0[2] + u[2] * s),
                (u[0] * v, u[1] * v, u[2] * v), (u[0] * a, u[1] * a, u[2] * a))


class Stop:
    """From position ``p0`` moving at ``v0`` at ``t0``: decelerate to rest along the minimum-jerk curve with a
    peak deceleration ``acc``; then hold where it stopped."""

    def __init__(self, t0: float, p0: Vec, v0: Vec, acc: float):
        self.t0, self.p0, self.v0 = t0, tuple(float(x) for x in p0), tuple(float(x) for x in v0)
        sp = math.sqrt(sum(x * x for x in self.v0))
        self.tb = SHAPE * sp / acc if sp > 1e-6 else 0.0
        self.t_end = t0 + self.tb
        self.end = self.p = tuple(self.p0[i] + 0.5 * self.v0[i] * self.tb for i in range(3))

    def at(self, t: float) -> Sample:
        if t >= self.t_end:
            return self.end, ZERO, ZERO
        tb = self.tb
        tau = max(0.0, t - self.t0) / tb
        k, kv, ka = tb * (tau - _is(tau)), 1.0 - _s(tau), -_ds(tau) / tb
        v0, p0 = self.v0, self.p0
        return ((p0[0] + v0[0] * k, p0[1] + v0[1] * k, p0[2] + v0[2] * k),
                (v0[0] * kv, v0[1] * kv, v0[2] * kv), (v0[0] * ka, v0[1] * ka, v0[2] * ka))


class Chain:
    """References flown one after the other (each starting where and when the previous ends)."""

    def __init__(self, *parts):
        self.parts = parts
        self.end = self.p = parts[-1].end
        self.t_end = parts[-1].t_end

    def at(self, t: float) -> Sample:
        for part in self.parts[:-1]:
            if t < part.t_end:
                return part.at(t)
        return self.parts[-1].at(t)


class VelocityTrack:
    """Integrates a commanded velocity with the acceleration limited (stepped once per control period):
    GUIDED velocity setpoints and the landing descent.  ``target`` is set by the owner each step or once.
    With ``jerk`` (m/s^3) the acceleration itself slews at that rate, toward min(acc, sqrt(2 jerk |dv|)) along
    the velocity error, so it also falls to zero as the velocity arrives (no acceleration step for the attitude
    loop to chase); without, the acceleration steps."""

    def __init__(self, t0: float, p0: Vec, v0: Vec, acc: float, jerk: float | None = None):
        self.t = t0
        self.p = list(float(x) for x in p0)
        self.v = list(float(x) for x in v0)
        self.a = [0.0, 0.0, 0.0]
        self.acc = acc
        self.jerk = jerk
        self.target = list(self.v)
        self.t_end = math.inf
        self.end = tuple(self.p)

    def _jerk_step(self, dt: float) -> None:
        dv = [self.target[i] - self.v[i] for i in range(3)]
        n = math.sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
        j = self.jerk
        mag = min(self.acc, math.sqrt(2.0 * j * n)) / n if n > 1e-9 else 0.0
        da = [dv[i] * mag - self.a[i] for i in range(3)]
        m = math.sqrt(da[0] * da[0] + da[1] * da[1] + da[2] * da[2])
        k = 1.0 if m <= j * dt else j * dt / m
        a = [self.a[i] + da[i] * k for i in range(3)]
        if n <= 1e-9 or math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]) * dt >= n:
            a = [dv[i] / dt for i in range(3)] if n > 1e-9 else [0.0, 0.0, 0.0]    # arrives this step
        for i in range(3):
            self.p[i] += (self.v[i] + 0.5 * a[i] * dt) * dt
            self.v[i] += a[i] * dt
            self.a[i] = a[i]

    def at(self, t: float) -> Sample:
        dt = t - self.t
        if dt > 0.0 and self.jerk is not None:
            self.t = t
            self._jerk_step(dt)
        elif dt > 0.0:
            self.t = t
            dv = [self.target[i] - self.v[i] for i in range(3)]
            n = math.sqrt(dv[0] * dv[0] + dv[1] * dv[1] + dv[2] * dv[2])
            lim = self.acc * dt
            k = 1.0 if n <= lim else lim / n
            for i in range(3):
                step = dv[i] * k
                self.p[i] += (self.v[i] + 0.5 * step) * dt
                self.v[i] += step
                self.a[i] = step / dt
        self.end = (self.p[0], self.p[1], self.p[2])
        return self.end, (self.v[0], self.v[1], self.v[2]), (self.a[0], self.a[1], self.a[2])


class YawMove:
    """Heading from ``y0`` to ``y1`` (the shorter way) at a limited rate; rad."""

    def __init__(self, t0: float, y0: float, y1: float, rate: float):
        self.t0, self.y0 = t0, y0
        self.dy = (y1 - y0 + math.pi) % (2.0 * math.pi) - math.pi
        self.prof = Profile1D(abs(self.dy), rate, 2.0 * rate)
        self.t_end = t0 + self.prof.duration
        self.end = y1

    def at(self, t: float) -> float:
        s = self.prof.at(t - self.t0)[0]
        return self.y0 + math.copysign(s, self.dy)


class Seek:
    """Toward a target that may move (streamed GUIDED position setpoints), from any current velocity: each
    step the wanted velocity points at the target with the speed min(v_max, sqrt(2 k a d), d / tau) (so it
    can always stop in the distance left), and the velocity slews to it at ``acc``; arrives at rest.  Speed
    limits per direction as ``Leg``."""

    TAU = 1.0          # s: final approach time constant
    K = 0.7            # braking margin on the deceleration

    def __init__(self, t0: float, p0: Vec, v0: Vec, target: Vec, v_h: float, v_up: float, v_dn: float,
                 acc: float):
        self.track = VelocityTrack(t0, p0, v0, acc)
        self.v_h, self.v_up, self.v_dn, self.acc = v_h, v_up, v_dn, acc
        self.t_end = math.inf
        self.set_target(target)

    def set_target(self, target: Vec) -> None:
        self.end = self.p = (float(target[0]), float(target[1]), float(target[2]))
        self.arrived = False

    def at(self, t: float) -> Sample:
        tr = self.track
        if self.arrived:
            return self.end, ZERO, ZERO
        d = [self.end[i] - tr.p[i] for i in range(3)]
        dist = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        sp = math.sqrt(tr.v[0] ** 2 + tr.v[1] ** 2 + tr.v[2] ** 2)
        if dist < 1e-3 and sp < 1e-2:
            self.arrived = True
            self.t_end = t
            return self.end, ZERO, ZERO
        if dist > 1e-9:
            u = (d[0] / dist, d[1] / dist, d[2] / dist)
            h = math.hypot(u[0], u[1])
            vz = self.v_dn if u[2] > 0 else self.v_up
            vmax = min(self.v_h / h if h > 1e-9 else math.inf, vz / abs(u[2]) if abs(u[2]) > 1e-9 else math.inf)
            s = min(vmax, math.sqrt(2.0 * self.K * self.acc * dist), dist / self.TAU)
            tr.target = [u[0] * s, u[1] * s, u[2] * s]
        else:
            tr.target = [0.0, 0.0, 0.0]
        return tr.at(t)
