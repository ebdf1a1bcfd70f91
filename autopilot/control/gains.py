"""Controller gains as data (frozen dataclasses), produced by ``autopilot.control.design.tuning``.

Units: the baseline's loops output accelerations (m/s^2 for position and heave, rad/s^2 for attitude
and yaw), which the allocation turns into thrust and moments through the model's mass and inertia.  The
nonlinear controller's position gains are in 1/s (position -> velocity), its velocity PI in
(m/s^2)/(m/s), its attitude gains in 1/s (quaternion error -> rate reference), its rate PID in
(rad/s^2)/(rad/s).  All gains are tuned on the shipped hover models (``autopilot/data``: the 13-state
design model for the loop shapes, the 9-state one for the allocation) at the crossover frequencies and
phase margins stated in ``design/tuning.py``; ``tests/test_design.py`` checks each tuned loop's crossover
and phase margin on its design channel and the coupled margins on both models.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .pid import PIDGains


@dataclass(frozen=True)
class BaselineGains:
    horizontal: PIDGains          # position error (m) -> horizontal acceleration demand (m/s^2)
    heave: PIDGains               # altitude error (m) -> vertical acceleration demand (m/s^2, up)
    yaw: PIDGains                 # heading error (rad) -> yaw acceleration demand (rad/s^2)
    roll: PIDGains                # roll error (rad) -> roll acceleration demand (rad/s^2); PD
    pitch: PIDGains               # pitch error (rad) -> pitch acceleration demand (rad/s^2); PD
    max_tilt: float = 0.35        # rad: limit on the attitude reference from the position loop
    # integrators integrate only while the error is inside these bands (m, m, rad): far from the
    # setpoint a PID's integral would only store the transient and overshoot (conditional integration)
    band_horizontal: float = 0.1
    band_heave: float = 0.1
    band_yaw: float = 0.05
    crossover: dict = field(default_factory=dict, compare=False)  # rad/s per loop, as designed


@dataclass(frozen=True)
class NonlinearGains:
    kp_horizontal: float          # 1/s, position -> velocity reference
    kp_vertical: float            # 1/s
    vel_horizontal: PIDGains      # velocity error (m/s) -> acceleration (m/s^2); PI, saturated
    vel_vertical: PIDGains
    k_att_rp: float               # 1/s, quaternion-error -> rate reference (roll, pitch)
    k_att_yaw: float              # 1/s
    rate_rp: PIDGains             # rate error (rad/s) -> angular acceleration (rad/s^2)
    rate_yaw: PIDGains
    max_speed_horizontal: float = 3.0   # m/s
    max_speed_vertical: float = 1.0     # m/s
    max_tilt: float = 0.45              # rad
    crossover: dict = field(default_factory=dict, compare=False)


class GainError(ValueError):
    pass


def override_gains(gains, items: list[str] | None):
    """Replace gains from ``LOOP.FIELD=VALUE`` (a PID block's field) or ``FIELD=VALUE`` strings."""
    import dataclasses
    import math

    out = gains
    for item in items or []:
        if "=" not in item:
            raise GainError(f"--gain expects NAME=VALUE, got {item!r}")
        name, text = (s.strip() for s in item.split("=", 1))
        try:
            value = float(text)
        except ValueError:
            raise GainError(f"gain {name}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise GainError(f"gain {name}: value must be finite")
        top = {f.name for f in dataclasses.fields(out)} - {"crossover"}
        head, _, tail = name.partition(".")
        if head not in top:
            raise GainError(f"unknown gain {name!r} for {type(out).__name__} (known: {', '.join(sorted(top))})")
        cur = getattr(out, head)
        if isinstance(cur, PIDGains):
            fields = {f.name for f in dataclasses.fields(cur)} - {"derivative_on_measurement",
                                                                   "conditional_integration"}
            if tail not in fields:
                raise GainError(f"unknown field {tail!r} of gain block {head} (known: {', '.join(sorted(fields))})")
            try:
                new = dataclasses.replace(cur, **{tail: value})
            except ValueError as exc:
                raise GainError(f"gain {name} = {value:g}: {exc}") from None
            out = dataclasses.replace(out, **{head: new})
        else:
            if tail:
                raise GainError(f"gain {head} is a number, not a block: use {head}=VALUE")
            out = dataclasses.replace(out, **{head: value})
    return out
