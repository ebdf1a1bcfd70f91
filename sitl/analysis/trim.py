"""Hover trim of the nonlinear model (thesis sec. 3.4).

The trim solves the six force and moment balances of the free vehicle for six unknowns: the collectives
(theta_s0, theta_a0), the cyclics (theta_lc, theta_ls) and the roll and pitch attitude, with zero body rates,
zero ground speed, flapping and servos at their steady values, and the given steady wind.  In still air this
is the thesis's trim: level, zero cyclic, thrust = weight (+ the tiny fuselage download) and balanced rotor
torques; the thrust ratio of eq. 11 then follows from the interaction coefficient k and is reported, not
imposed (three conditions, two collectives: see equations-notes.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import model
from ..params import THRUST_RATIO_HOVER, EnvironmentParams, VehicleParams
from ..plant import Plant, PlantError, euler_to_quat, quat_to_dcm

TRIM_ALTITUDE = 20.0  # m: well clear of the ground contact model
TRIM_TOL = 1e-9       # residual (accelerations, m/s^2 and rad/s^2) accepted as trimmed


class TrimError(RuntimeError):
    """No hover trim exists for these parameters (or the solver could not find it)."""


@dataclass
class Trim:
    u: np.ndarray              # [theta_s0, theta_lc, theta_ls, theta_a0] (rad)
    roll: float                # rad
    pitch: float               # rad
    flapping: np.ndarray       # [a_up, b_up, a_low, b_low] (rad)
    state: np.ndarray          # full model state at trim (model.NX)
    aux: np.ndarray            # model aux outputs at trim
    residual: float            # max |acceleration| left
    weight: float              # N
    density: float             # kg/m^3
    extra: dict = field(default_factory=dict)

    def summary(self, vehicle: VehicleParams) -> dict:
        a = self.aux
        s0, lc, ls, a0 = (float(v) for v in self.u)
        t_up, t_low = float(a[model.AUX_T_UP]), float(a[model.AUX_T_LOW])
        return {
            "thrust_upper_N": t_up,
            "thrust_lower_N": t_low,
            "weight_N": self.weight,
            "thrust_ratio": t_up / t_low if t_low != 0 else math.inf,
            "thrust_ratio_eq11": THRUST_RATIO_HOVER,
            "torque_upper_Nm": float(a[model.AUX_Q_UP]),
            "torque_lower_Nm": float(a[model.AUX_Q_LOW]),
            "theta_s0_deg": math.degrees(s0),
            "theta_a0_deg": math.degrees(a0),
            "theta_lc_deg": math.degrees(lc),
            "theta_ls_deg": math.degrees(ls),
            "collective_upper_deg": math.degrees(s0 + a0),
            "collective_lower_deg": math.degrees(s0 - a0),
            "collective_range_deg": [math.degrees(vehicle.collective_min), math.degrees(vehicle.collective_max)],
            "roll_deg": math.degrees(self.roll),
            "pitch_deg": math.degrees(self.pitch),
            "power_W": float(a[model.AUX_POWER]),
            "inflow_upper": float(a[model.AUX_LAM_UP]),
            "inflow_lower": float(a[model.AUX_LAM_LOW]),
            "induced_velocity_upper_m_s": float(a[model.AUX_LAM_UP]) * vehicle.tip_speed,
            "ct_upper": t_up / (self.density * vehicle.disk_area * vehicle.tip_speed**2),
            "ct_lower": t_low / (self.density * vehicle.disk_area * vehicle.tip_speed**2),
            "density_kg_m3": self.density,
            "residual": self.residual,
            **self.extra,
        }


def steady_flapping(plant: Plant, x: np.ndarray, u, wind_ned, rho) -> np.ndarray:
    """Quasi-steady tip-path-plane tilts at state x (the flap equations are affine in the tilts)."""
    c = plant.vehicle
    x0 = np.array(x, dtype=float)
    x0[13:17] = 0.0
    xdot, _ = plant.derivatives(x0, u, wind_ned, rho)
    out = np.empty(4)
    for i, sgn in ((0, 1.0), (1, -1.0)):
        ab, ba = sgn * c.flap_coupling_ab, sgn * c.flap_coupling_ba
        J = np.array([[-1.0, ab], [ba, -1.0]]) / c.flap_time_constant
        if abs(1.0 - ab * ba) < 1e-12:
            raise TrimError(f"the flapping has no steady state: flap_coupling_ab * flap_coupling_ba = {ab * ba:g}")
        out[2 * i: 2 * i + 2] = -np.linalg.solve(J, xdot[13 + 2 * i: 15 + 2 * i])
    return out


def quasi_steady(plant: Plant, x: np.ndarray, u, wind_ned, rho) -> np.ndarray:
    """x with the servos at the mixed command and the flapping at its steady value."""
    x = np.array(x, dtype=float)
    servo = np.empty(6)
    model.mix(np.asarray(u, dtype=float), plant.consts, servo)
    x[17:23] = servo
    x[13:17] = steady_flapping(plant, x, u, wind_ned, rho)
    return x


def _state(roll, pitch, yaw=0.0, altitude=TRIM_ALTITUDE, vel_ned=(0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(model.NX)
    x[2] = -altitude
    x[3:7] = euler_to_quat(roll, pitch, yaw)
    x[7:10] = quat_to_dcm(x[3:7]).T @ np.asarray(vel_ned, dtype=float)
    return x


def hover_collective_guess(v: VehicleParams, env: EnvironmentParams) -> float:
    """Blade-element/momentum estimate of the mean collective for hover (rad)."""
    rho = env.air_density
    ct = v.mass * env.gravity / (2 * rho * v.disk_area * v.tip_speed**2)
    lam = math.sqrt(ct / 2) * 1.15
    return 3 * (2 * ct / (v.solidity * v.lift_slope) + lam / 2) + v.zero_lift_angle


BALANCES = ("body-x force", "body-y force", "vertical force", "roll moment", "pitch moment", "yaw moment")


def _no_trim_reason(vehicle: VehicleParams, rho: float, weight: float, z, r) -> str:
    """One line: which balance is left unmet and which actuator limit (if any) stops it."""
    s0, a0, lc, ls = z[0], z[1], z[2], z[3]
    lo, hi = vehicle.collective_min, vehicle.collective_max
    tol = 1e-6
    limits = []
    for name, val in (("upper", s0 + a0), ("lower", s0 - a0)):
        if val >= hi - tol:
            limits.append(f"the {name} collective at its {math.degrees(hi):.1f} deg maximum")
        elif val <= lo + tol:
            limits.append(f"the {name} collective at its {math.degrees(lo):.1f} deg minimum")
    for name, val in (("lateral", lc), ("longitudinal", ls)):
        if abs(val) >= vehicle.cyclic_max - tol:
            limits.append(f"the {name} cyclic at its +-{math.degrees(vehicle.cyclic_max):.1f} deg limit")
    r = np.nan_to_num(np.asarray(r, dtype=float), nan=np.inf)
    worst = int(np.argmax(np.abs(r)))
    cause = ("; ".join(limits) if limits else
             "no actuator at a limit: the solver found no balance for these parameters")
    return (f"no hover trim at density {rho:.5g} kg/m^3 (weight {weight:.3g} N): the {BALANCES[worst]} balance "
            f"is left at {abs(r[worst]):.3g} (residual {float(np.max(np.abs(r))):.3g}) with {cause}")


def trim_hover(vehicle: VehicleParams, env: EnvironmentParams, altitude: float = TRIM_ALTITUDE,
               vel_ned=(0.0, 0.0, 0.0), initial=None) -> Trim:
    """Trim the free vehicle (no ground contact) in hover or steady flight at ground velocity vel_ned.

    ``initial`` = [theta_s0, theta_a0, theta_lc, theta_ls, roll, pitch] warm-starts the solver."""
    plant = Plant(vehicle, env)
    wind = np.array([env.wind_north, env.wind_east, env.wind_down])
    rho = env.air_density  # trim at the reference density, whatever the (ground-clear) altitude

    def residual(z):
        s0, a0, lc, ls, roll, pitch = z
        u = np.array([s0, lc, ls, a0])
        x = quasi_steady(plant, _state(roll, pitch, 0.0, altitude, vel_ned), u, wind, rho)
        xdot, _ = plant.derivatives(x, u, wind, rho)
        return np.concatenate([xdot[7:10], xdot[10:13] * 0.1])

    # scipy here, not at import: a ground start (mars-sitl) needs no trim
    from scipy.optimize import least_squares, root

    guess = hover_collective_guess(vehicle, env)
    z0 = np.array([guess, 0.0, 0.0, 0.0, 0.0, 0.0])
    try:
        sol = root(residual, z0 if initial is None else np.asarray(initial, dtype=float), method="hybr",
                   options={"xtol": 1e-13})
        z = sol.x
        res = float(np.max(np.abs(residual(z))))
        if not res < TRIM_TOL:
            # no exact root near the guess: the least-squares fit tells how far from a trim we are
            sol = least_squares(residual, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm", max_nfev=3000)
            z = sol.x
            res = float(np.max(np.abs(residual(z))))
    except PlantError as exc:
        raise TrimError(f"trim failed: {exc}") from None
    s0, a0, lc, ls, roll, pitch = (float(v) for v in z)
    u = np.array([s0, lc, ls, a0])
    weight = vehicle.mass * env.gravity
    if not res <= TRIM_TOL:   # (NaN too)
        raise TrimError(_no_trim_reason(vehicle, rho, weight, z, residual(z)))
    x = quasi_steady(plant, _state(roll, pitch, 0.0, altitude, vel_ned), u, wind, rho)
    xdot, aux = plant.derivatives(x, u, wind, rho)
    # body-z non-gravity force = -(thrusts, nearly along -z) + fuselage force: what is left is the download
    download = aux[model.AUX_SPECIFIC_FORCE + 2] * vehicle.mass + aux[model.AUX_T_UP] + aux[model.AUX_T_LOW]
    return Trim(u=u, roll=roll, pitch=pitch, flapping=x[13:17].copy(), state=x, aux=aux.copy(),
                residual=float(np.max(np.abs(xdot[7:13]))), weight=weight, density=rho,
                extra={"fuselage_download_N": float(download)})
