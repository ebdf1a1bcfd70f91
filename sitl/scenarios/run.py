"""Run a scenario: plant + controller in process, metrics in the thesis's terms, plots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from autopilot.control.base import make_controller
from autopilot.control.gains import override_gains
from autopilot.control.tuning_defaults import default_gains
from autopilot.core import FlightCore, TrajectoryGuidance
from autopilot.hover_model import HoverModel

from .. import params as P
from ..analysis.trim import trim_hover
from ..plant import Plant, quat_to_euler, tilt_angle
from ..runner import InProcessRunner
from . import AXES, NAMES, Scenario, build

SETTLE_BAND = 0.02  # 2 % of the move


class ScenarioError(ValueError):
    pass


def _axis_series(log, axis: str) -> tuple[np.ndarray, np.ndarray]:
    if axis == "yaw":
        y = np.unwrap([quat_to_euler(q)[2] for q in log.state[:, 3:7]])
        return y, log.ref[:, 3]
    k = AXES.index(axis)
    return log.state[:, k], log.ref[:, k]


def step_metrics(log, sc: Scenario) -> tuple[dict, dict]:
    """Worst overshoot (% of the move) and 2 % settling time (s) per axis over the scenario's moves."""
    over = {a: None for a in AXES}
    settle = {a: None for a in AXES}
    t = log.t
    for mv in sc.trajectory.moves(sc.duration):
        if sc.land_at is not None and mv.t1 >= sc.land_at - 1e-9:
            continue  # the touchdown is not a move to settle on (the ground stops it)
        y, _ = _axis_series(log, mv.axis)
        amp = mv.end - mv.start
        win = (t >= mv.t0) & (t < mv.window_end)
        if not win.any():
            continue
        yy, tt = y[win], t[win]
        os_pct = max(0.0, float(np.max(np.sign(amp) * (yy - mv.end)))) / abs(amp) * 100.0
        outside = np.abs(yy - mv.end) > SETTLE_BAND * abs(amp)
        if outside[-1]:
            ts = math.inf  # not settled inside its window
        else:
            last = np.nonzero(outside)[0]
            t_in = tt[last[-1] + 1] if last.size else tt[0]
            ts = max(0.0, float(t_in - mv.t0))
        over[mv.axis] = os_pct if over[mv.axis] is None else max(over[mv.axis], os_pct)
        settle[mv.axis] = ts if settle[mv.axis] is None else max(settle[mv.axis], ts)
    return over, settle


def cross_coupling(log, sc: Scenario) -> dict:
    """Largest error on the *other* position axes while one axis moves (m), per moving axis."""
    out = {a: None for a in AXES}
    t = log.t
    e = log.state[:, 0:3] - log.ref[:, 0:3]
    for mv in sc.trajectory.moves(sc.duration):
        win = (t >= mv.t0) & (t < mv.window_end)
        if not win.any() or (sc.land_at is not None and mv.t1 >= sc.land_at - 1e-9):
            continue
        others = [k for k in range(3) if AXES[k] != mv.axis]
        v = float(np.max(np.abs(e[win][:, others])))
        out[mv.axis] = v if out[mv.axis] is None else max(out[mv.axis], v)
    return out


def metrics(log, sc: Scenario, env: P.EnvironmentParams) -> dict:
    err = np.linalg.norm(log.state[:, 0:3] - log.ref[:, 0:3], axis=1)
    over, settle = step_metrics(log, sc)
    gust_err = None
    if env.gust_speed > 0 and env.gust_duration > 0:
        w = (log.t >= env.gust_start) & (log.t <= env.gust_start + 10.0)
        gust_err = float(np.max(err[w])) if w.any() else None
    return {
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "max_error_m": float(np.max(err)),
        "max_error_gust_m": gust_err,
        "final_error_m": float(err[-1]),
        "overshoot_pct": over,
        "settling_time_s": settle,
        "saturation_fraction": float(np.mean(log.saturated)),
        "cross_coupling_m": cross_coupling(log, sc),
        "max_tilt_deg": float(np.degrees(np.max(tilt_angle(log.state[:, 3:7])))),
    }


def run_scenario(name: str, controller: str = "nonlinear", vehicle: str = "ingenuity", seed: int = 0,
                 sets: list[str] | None = None, plot_dir: str | None = None, gains=None,
                 gain_sets: list[str] | None = None, log_path: str | None = None) -> dict:
    if name not in NAMES:
        raise ScenarioError(f"unknown scenario {name!r}: choose one of {', '.join(NAMES)}")
    v0, e0 = P.preset(vehicle)
    values = dict(build(name, 0.0).env_defaults)  # the scenario's environment, unless --set says otherwise
    values.update(P.parse_sets(sets))
    v, e = P.with_overrides(v0, e0, values)
    plant = Plant(v, e)
    rest = plant.resting_state()[2]
    sc = build(name, rest)  # references start from (and land at) the resting height of the plant flown
    model = HoverModel.load(vehicle)
    base = default_gains(controller, vehicle) if gains is None else gains
    ctrl = make_controller(controller, model, override_gains(base, gain_sets))
    if sc.start == "hover":
        tr = trim_hover(v, e)
        x0 = plant.hover_state(sc.start_altitude, tr)
        u0 = np.asarray(tr.u, dtype=float)
    else:
        x0 = plant.resting_state()
        u0 = None   # idle
    core = FlightCore(model, ctrl, TrajectoryGuidance(sc.trajectory, sc.land_at))
    runner = InProcessRunner(v, e, core, seed=seed, u0=u0)
    log = runner.run(x0, sc.duration, on_ground=sc.start == "ground")
    landed = {"latched": sc.land_at is not None and core.landed}
    out = {
        "scenario": name,
        "controller": controller,
        "vehicle": vehicle,
        "seed": seed,
        "stable": bool(log.stable),
        "reason": log.reason or None,
        **metrics(log, sc, e),
        "sim_time_s": float(log.t[-1]),
        "wall_time_s": float(log.wall_time_s),
        "landed": landed["latched"] if sc.land_at is not None else None,
        "overrides": values,
    }
    warn = []
    if out["saturation_fraction"] > 0.2:
        warn.append(f"actuators at a limit in {100 * out['saturation_fraction']:.0f} % of the control steps: "
                    "the vehicle lacks control authority here")
    if sc.land_at is not None and not landed["latched"] and log.stable:
        warn.append("the vehicle did not land by the end of the scenario")
    if out["max_error_m"] > 2.0 and sc.start == "ground" and log.state[:, 2].min() > rest - 0.1:
        warn.append("the vehicle never left the ground")
    out["warnings"] = warn
    if plot_dir:
        from .plots import plot_run

        out["plots"] = plot_run(log, sc, v, e, Path(plot_dir), f"{name}_{controller}")
    if log_path:
        from .plots import flight_record

        flight_record(log, sc, v, e, f"{name}, {controller} controller").save(log_path)
        out["log"] = str(log_path)
    out["_log"] = log
    return out

