"""Discrete PID block for the 500 Hz flight controller, with a continuous twin for analysis.

Structure (continuous-time idealisation, all signals SI)::

    u = sat( kp*e + I + D + u_ff ),           I' = ki*e + kaw*(u - v)   (v = unsaturated u)
    D = kd*s/(tau_d*s + 1) applied to x,      x = -y  (derivative on measurement, default)
                                              x =  e  (derivative on error)

Discretisation (one call of :meth:`PID.step` per sample, ``dt`` = time since the previous
call, passed in by the caller; nothing here reads a clock):

* **Integral**: trapezoidal (Tustin) rule ``I_k = I_{k-1} + ki*dt*(e_k + e_{k-1})/2``.
  It is exact for a piecewise-linear error and has no phase error (only a magnitude error
  of about (w*dt)^2/12), so it matches ``ki/s`` closely. Integration starts at the first
  call after construction/:meth:`PID.reset` (that call only records ``e_0``).
* **Derivative filter**: backward Euler, ``s -> (1 - z^-1)/dt``::

      D_k = (tau_d*D_{k-1} + kd*dx_k) / (tau_d + dt)

  with ``dx_k = x_k - x_{k-1}`` (differencing) or ``dx_k = dt*xdot_k`` when a measured
  rate (e.g. gyro) is supplied. Backward Euler is used rather than Tustin because its
  pole ``tau_d/(tau_d+dt)`` lies in [0, 1) for every ``tau_d >= 0`` (no ringing, and
  ``tau_d = 0`` is a plain backward difference), whereas the Tustin pole
  ``(2 tau_d - dt)/(2 tau_d + dt)`` goes negative for ``tau_d < dt/2``. The price is the
  usual half-sample lag of a backward difference, ~w*dt/2 rad on the D term when
  differencing; with a measured rate the D path is only a low-pass, with no such lag.
  The first differencing sample after a reset yields ``dx = 0`` (no derivative kick).
* **Back-calculation anti-windup**: the excess ``u_{k-1} - v_{k-1}`` of the previous sample
  is fed back with the zero-order-hold factor ``1 - exp(-kaw*dt)`` (= kaw*dt for small
  kaw*dt), so the tracking loop is stable for any ``kaw*dt`` (deadbeat as kaw*dt -> inf).
  ``kaw = 0`` disables it.
* **Conditional integration** (optional): the error increment of a sample is dropped when
  applying it would leave the output saturated in the same direction as the increment.
* **Integrator limits** ``[i_min, i_max]`` are applied after every update.

Linear (unsaturated) behaviour equals :meth:`PIDGains.discrete_transfer_function`;
:meth:`PIDGains.transfer_function` is the continuous ``kp + ki/s + kd s/(tau_d s + 1)``
that it approximates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

if TYPE_CHECKING:                 # python-control takes seconds to import: the flight code never needs it,
    import control  # only the design-time transfer functions below (imported there)

__all__ = ["PIDGains", "PIDState", "PID"]

_INF = math.inf


@dataclass(frozen=True)
class PIDGains:
    """PID gains and limits (SI units of the loop; integrator state in output units).

    kp: proportional gain; ki: integral gain (1/s); kd: derivative gain (s);
    tau_d: derivative filter time constant (s, >= 0); out_min/out_max: output limits;
    i_min/i_max: limits on the integrator state (output units); kaw: back-calculation
    anti-windup gain (1/s, 0 = off; a common choice is 1/sqrt(Ti*Td) or 1/Ti);
    derivative_on_measurement: D acts on -y instead of e (no setpoint kick);
    conditional_integration: stop integrating error while it would deepen saturation.
    """

    kp: float
    ki: float
    kd: float
    tau_d: float
    out_min: float = -_INF
    out_max: float = _INF
    i_min: float = -_INF
    i_max: float = _INF
    kaw: float = 0.0
    derivative_on_measurement: bool = True
    conditional_integration: bool = False

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_d", "kaw"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"PIDGains.{name} must be finite, got {value!r}")
        for name in ("out_min", "out_max", "i_min", "i_max"):
            if math.isnan(getattr(self, name)):
                raise ValueError(f"PIDGains.{name} must not be NaN")
        if self.tau_d < 0.0:
            raise ValueError(f"PIDGains.tau_d must be >= 0, got {self.tau_d}")
        if self.kaw < 0.0:
            raise ValueError(f"PIDGains.kaw must be >= 0, got {self.kaw}")
        if not self.out_min <= self.out_max:
            raise ValueError(f"out_min ({self.out_min}) must be <= out_max ({self.out_max})")
        if not self.i_min <= self.i_max:
            raise ValueError(f"i_min ({self.i_min}) must be <= i_max ({self.i_max})")

    def with_(self, **changes) -> PIDGains:
        """Copy with some fields changed (validated)."""
        return replace(self, **changes)

    # ---- continuous-time counterparts (linear region, no saturation) ----------------------

    def transfer_function(self) -> control.TransferFunction:
        """Continuous C(s) = kp + ki/s + kd*s/(tau_d*s + 1), from error to output.

        This is the feedback path for both structures: with derivative on measurement the
        output is u = C_r(s) r - C(s) y, so the loop transfer function (break at u) is
        C(s)*P(s) either way; only the setpoint path differs (see
        :meth:`setpoint_transfer_function`, :meth:`two_dof_transfer_function`).
        Terms with zero gain are left out so no pole-zero cancellations are created.
        With kd != 0 and tau_d == 0 the result is improper (kd*s); use tau_d > 0 for
        state-space work.
        """
        return _pid_tf(self.kp, self.ki, self.kd, self.tau_d)

    def setpoint_transfer_function(self) -> control.TransferFunction:
        """C_r(s), reference -> output: kp + ki/s with derivative on measurement, else C(s)."""
        if self.derivative_on_measurement:
            return _pid_tf(self.kp, self.ki, 0.0, self.tau_d)
        return self.transfer_function()

    def two_dof_transfer_function(self) -> control.TransferFunction:
        """1x2 transfer function [C_r(s), -C(s)] from inputs (r, y) to u."""
        cr = self.setpoint_transfer_function()
        cy = -self.transfer_function()
        import control

        return control.tf(
            [[cr.num[0][0], cy.num[0][0]]],
            [[cr.den[0][0], cy.den[0][0]]],
            inputs=["r", "y"],
            outputs=["u"],
        )

    def discrete_transfer_function(self, dt: float) -> control.TransferFunction:
        """Exact z-domain C(z) of :class:`PID` in its linear region (differencing D), step dt.

        C(z) = kp + ki*dt/2*(z + 1)/(z - 1) + kd*(z - 1)/((tau_d + dt)*z - tau_d).
        """
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        import control

        c = control.tf([self.kp], [1.0], dt)
        if self.ki != 0.0:
            c = c + control.tf([self.ki * dt / 2.0, self.ki * dt / 2.0], [1.0, -1.0], dt)
        if self.kd != 0.0:
            c = c + control.tf([self.kd, -self.kd], [self.tau_d + dt, -self.tau_d], dt)
        return c


def _pid_tf(kp: float, ki: float, kd: float, tau: float) -> control.TransferFunction:
    if kd != 0.0 and ki != 0.0:
        num = [kp * tau + kd, kp + ki * tau, ki]
        den = [tau, 1.0, 0.0]
    elif kd != 0.0:
        num = [kp * tau + kd, kp]
        den = [tau, 1.0]
    elif ki != 0.0:
        num = [kp, ki]
        den = [1.0, 0.0]
    else:
        num, den = [kp], [1.0]
    if den[0] == 0.0:  # tau == 0 with a D term: drop the leading zero (improper kd*s)
        den = den[1:]
    import control

    return control.tf(num, den)


@dataclass
class PIDState:
    """Complete mutable state of a :class:`PID` (copy it to checkpoint)."""

    integrator: float = 0.0
    derivative: float = 0.0
    prev_error: float | None = None
    prev_derivative_input: float | None = None
    output: float = 0.0
    unsaturated_output: float = 0.0
    p_term: float = 0.0

    def copy(self) -> PIDState:
        return replace(self)


class PID:
    """Discrete PID with filtered derivative, output saturation and anti-windup.

    Deterministic and clock-free: the same calls give bit-identical results, and the whole
    state is :attr:`state` (a :class:`PIDState`), which can be copied and restored.
    """

    __slots__ = ("_gains", "_s")

    def __init__(self, gains: PIDGains, state: PIDState | None = None) -> None:
        if not isinstance(gains, PIDGains):
            raise TypeError("gains must be a PIDGains")
        self._gains = gains
        self._s = state.copy() if state is not None else PIDState()

    # ---- configuration / state -----------------------------------------------------------

    @property
    def gains(self) -> PIDGains:
        return self._gains

    @gains.setter
    def gains(self, gains: PIDGains) -> None:
        """Change gains online; the integrator is stored in output units, so no bump in I."""
        if not isinstance(gains, PIDGains):
            raise TypeError("gains must be a PIDGains")
        self._gains = gains
        self._s.integrator = min(max(self._s.integrator, gains.i_min), gains.i_max)

    @property
    def state(self) -> PIDState:
        """A copy of the internal state (checkpoint)."""
        return self._s.copy()

    def restore(self, state: PIDState) -> None:
        """Restore a checkpoint taken with :attr:`state`."""
        self._s = state.copy()

    def reset(self, integrator: float = 0.0) -> None:
        """Return to rest; optionally preload the integrator (clamped to its limits)."""
        if not math.isfinite(integrator):
            raise ValueError("integrator preload must be finite")
        g = self._gains
        self._s = PIDState(integrator=min(max(integrator, g.i_min), g.i_max))

    def hold_integrator(self, value: float) -> None:
        """Set the integrator back to ``value`` (conditional integration against a limit that lies
        outside the block, e.g. the allocation's), clamped to the integrator limits."""
        g = self._gains
        self._s.integrator = min(max(float(value), g.i_min), g.i_max)

    def limit_output(self, achieved: float) -> None:
        """Record that a limit downstream delivered only ``achieved`` of this step's output, so the
        back-calculation anti-windup acts on that excess at the next step."""
        self._s.output = float(achieved)

    # ---- outputs of the last step -------------------------------------------------------

    @property
    def output(self) -> float:
        """Saturated output of the last step."""
        return self._s.output

    @property
    def unsaturated_output(self) -> float:
        """Output before the [out_min, out_max] limiter, last step."""
        return self._s.unsaturated_output

    @property
    def saturated(self) -> bool:
        """True if the last unsaturated output lay outside [out_min, out_max]."""
        return self._s.output != self._s.unsaturated_output

    @property
    def p_term(self) -> float:
        return self._s.p_term

    @property
    def i_term(self) -> float:
        return self._s.integrator

    @property
    def d_term(self) -> float:
        return self._s.derivative

    # ---- the step ----------------------------------------------------------------------

    def step(
        self,
        error: float,
        dt: float,
        measurement_rate: float | None = None,
        *,
        measurement: float | None = None,
        error_rate: float | None = None,
        feedforward: float = 0.0,
    ) -> float:
        """Advance one sample and return the saturated output.

        error: e = r - y at this sample. dt: time since the previous call (s, > 0).
        measurement_rate: measured dy/dt (e.g. gyro); used instead of differencing when the
        derivative acts on the measurement. measurement: y, differenced when no rate is
        given (derivative on measurement). error_rate: de/dt, optional, for derivative on
        error (otherwise e is differenced). feedforward: added before saturation (kept out
        of the integrator, but included in the anti-windup excess).
        """
        g = self._gains
        s = self._s
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be positive and finite, got {dt!r}")
        if not (math.isfinite(error) and math.isfinite(feedforward)):
            raise ValueError("error and feedforward must be finite")

        # -- derivative input x and its increment dx over this sample
        if g.derivative_on_measurement:
            if error_rate is not None:
                raise ValueError("error_rate given but derivative_on_measurement=True")
            x = None if measurement is None else -float(measurement)
            xdot = None if measurement_rate is None else -float(measurement_rate)
            if g.kd != 0.0 and x is None and xdot is None:
                raise ValueError("derivative on measurement needs measurement or measurement_rate")
        else:
            if measurement_rate is not None:
                raise ValueError("measurement_rate given but derivative acts on the error; use error_rate")
            x = float(error)
            xdot = None if error_rate is None else float(error_rate)
        if (x is not None and not math.isfinite(x)) or (xdot is not None and not math.isfinite(xdot)):
            raise ValueError("derivative inputs must be finite")

        if g.kd != 0.0:
            if xdot is not None:
                dx = xdot * dt
            elif s.prev_derivative_input is None:
                dx = 0.0
            else:
                dx = x - s.prev_derivative_input
            d = (g.tau_d * s.derivative + g.kd * dx) / (g.tau_d + dt)
        else:
            d = 0.0
        s.prev_derivative_input = x

        # -- integrator: back-calculation from the previous sample, then the error increment
        integ = s.integrator
        if g.kaw > 0.0:
            integ += -math.expm1(-g.kaw * dt) * (s.output - s.unsaturated_output)
        if s.prev_error is None:
            di = 0.0
        else:
            di = g.ki * dt * 0.5 * (error + s.prev_error)
        p = g.kp * error
        if g.conditional_integration and di != 0.0:
            v_try = p + min(max(integ + di, g.i_min), g.i_max) + d + feedforward
            if (v_try > g.out_max and di > 0.0) or (v_try < g.out_min and di < 0.0):
                di = 0.0
        integ = min(max(integ + di, g.i_min), g.i_max)

        v = p + integ + d + feedforward
        u = min(max(v, g.out_min), g.out_max)

        s.integrator = integ
        s.derivative = d
        s.prev_error = float(error)
        s.p_term = p
        s.unsaturated_output = v
        s.output = u
        return u
