"""Run a scenario: plant + flight core in process (or through the two processes, ``shell="lockstep"``),
metrics in the thesis's terms (and the estimate's, with ``feedback="ekf"``), plots."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from autopilot.control.base import Setpoint
from autopilot.control.gains import override_gains
from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.core import FEEDBACKS, GuidanceOutput, TrajectoryGuidance
from autopilot.hil_link import build_core
from autopilot.hover_model import HoverModel

from .. import params as P
from ..plant import quat_to_dcm_batch, quat_to_euler, tilt_angle
from ..runner import InProcessRunner
from ..sensors import SensorSuite
from . import AXES, Scenario
from .setup import FlightSetup, ScenarioError, scenario_setup  # noqa: F401 (re-exported: the scenario API)

SETTLE_BAND = 0.02  # 2 % of the move
SHELLS = ("inprocess", "lockstep")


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


class TimeFaultLanding:
    """Guidance of the in-process scenario flights with the filter: the scenario's trajectory until the
    navigation filter latches a camera time fault, then a controlled landing where the estimate says the
    vehicle is: brake at ``brake_accel`` to a stop (constant deceleration from the estimated velocity),
    then descend at ``descent_rate`` to the resting height and touch down.  This is Ingenuity's Flight-53
    response (vision/IMU inconsistency -> immediate safe landing) and what the navigator's estimator
    failsafe does for missions in the autopilot process.  The status is read every ``check_every`` s
    (flight-software data, no truth)."""

    def __init__(self, inner: TrajectoryGuidance, estimator, rest_z: float, descent_rate: float = 1.0,
                 brake_accel: float = 0.5, check_every: float = 0.1):
        self.inner = inner
        self.estimator = estimator
        self.rest_z = float(rest_z)
        self.descent_rate = float(descent_rate)
        self.brake_accel = float(brake_accel)
        self.check_every = check_every
        self._next_check = 0.0
        self.fault_t: float | None = None
        self._p0 = self._v0 = np.zeros(3)
        self._tb = 0.0
        self._yaw = 0.0

    def update(self, t: float, est, landed: bool) -> GuidanceOutput:
        if self.fault_t is None:
            if t >= self._next_check:
                self._next_check = t + self.check_every
                if self.estimator.status.time_checks.fault:
                    self.fault_t = t
                    self._p0 = np.array(est.position, dtype=float)
                    self._v0 = np.array([est.velocity[0], est.velocity[1], 0.0], dtype=float)
                    self._tb = max(0.5, float(np.hypot(self._v0[0], self._v0[1])) / self.brake_accel)
                    self._yaw = float(self.inner.trajectory(t).yaw)
            if self.fault_t is None:
                return self.inner.update(t, est, landed)
        s, tb, p0, v0 = t - self.fault_t, self._tb, self._p0, self._v0
        if s < tb:       # braking: v = v0 (1 - s/tb), constant deceleration
            pos = p0 + v0 * (s - s * s / (2.0 * tb))
            return GuidanceOutput(Setpoint(position=pos, yaw=self._yaw, velocity=v0 * (1.0 - s / tb),
                                           acceleration=-v0 / tb), False)
        hold = p0 + v0 * (tb / 2.0)
        z = min(self.rest_z, p0[2] + self.descent_rate * (s - tb))
        down = z >= self.rest_z
        return GuidanceOutput(Setpoint(position=np.array([hold[0], hold[1], z]), yaw=self._yaw,
                                       velocity=np.array([0.0, 0.0, 0.0 if down else self.descent_rate])), down)


def innovation_rejects(estimator) -> dict:
    return {k: int(v) for k, v in estimator.status.innovation_rejects().items()}


def est_metrics(log) -> dict:
    """The estimate (``log.est``: position, velocity NED, quaternion) against the truth (``log.state``)."""
    x = log.state
    est = log.est
    ok = np.all(np.isfinite(est), axis=1)
    if not ok.any():
        return {}
    x, est = x[ok], est[ok]
    q = x[:, 3:7]
    R = quat_to_dcm_batch(q)          # body velocity -> NED with the true attitude
    v_ned = np.einsum("nij,nj->ni", R, x[:, 7:10])
    dp = est[:, 0:3] - x[:, 0:3]
    dv = est[:, 3:6] - v_ned
    qe = est[:, 6:10]
    dot = np.abs(np.sum(qe * q, axis=1)) / (np.linalg.norm(qe, axis=1) * np.linalg.norm(q, axis=1))
    att = 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))
    path = float(np.sum(np.linalg.norm(np.diff(x[:, 0:2], axis=0), axis=1)))
    drift = float(np.linalg.norm(dp[-1, 0:2]))
    from autopilot.estimation.consistency import attitude_split

    tilt, head = attitude_split(q, qe)       # observable tilt and unaided heading, apart
    return {
        "est_pos_err_max_m": float(np.max(np.linalg.norm(dp, axis=1))),
        "est_pos_drift_pct": (100.0 * drift / path) if path > 1e-6 else None,
        "est_vel_rms_mps": float(np.sqrt(np.mean(np.sum(dv**2, axis=1)))),
        "est_att_rms_deg": float(np.degrees(np.sqrt(np.mean(att**2)))),
        "est_tilt_rms_deg": float(np.degrees(np.sqrt(np.mean(tilt**2)))),
        "est_heading_rms_deg": float(np.degrees(np.sqrt(np.mean(head**2)))),
        "est_height_rms_m": float(np.sqrt(np.mean(dp[:, 2] ** 2))),
        "est_final_horizontal_err_m": drift,
        "path_length_m": path,
    }


def nav_record_path(log_path) -> Path:
    """Where the filter record of a flight log goes: beside it, ``NAME.nav.npz``."""
    p = Path(log_path)
    stem = p.name[:-4] if p.name.endswith(".npz") else p.name
    return p.with_name(stem + ".nav.npz")


def nav_figures(log, record, estimator) -> dict:
    """Consistency figures from the filter's record (``autopilot.estimation.consistency.figures``): heading
    sigma, NEES per group, NIS per source, resets (the tilt / heading rms come from ``est_metrics``)."""
    from autopilot.estimation.consistency import figures

    p = estimator.p
    f = figures(log.t, log.state, log.est, record.arrays(inputs=False), (p.imu_pos_x, p.imu_pos_y, p.imu_pos_z))
    f.pop("est_tilt_rms_deg", None)
    f.pop("est_heading_rms_deg", None)
    return f


def run_scenario(name: str, controller: str = "nonlinear", vehicle: str = "ingenuity", seed: int = 0,
                 sets: list[str] | None = None, plot_dir: str | None = None, gains=None,
                 gain_sets: list[str] | None = None, log_path: str | None = None, feedback: str = "truth",
                 shell: str = "inprocess", tlog_dir: str | None = None, duration: float | None = None,
                 ekf: dict | None = None, faults=()) -> dict:
    """Fly a scenario.  ``feedback`` truth|ekf (ekf: the sensors and the navigation filter in the loop);
    ``shell`` inprocess|lockstep (lockstep: through the sitl and autopilot processes over the HIL link at
    --speedup 0, same flight bit for bit; ``tlog_dir`` keeps its logs).  ``ekf``: navigation-filter parameter
    overrides by field name (``autopilot.estimation.EkfParams``, e.g. ``{"tchk_on": 0}``), in-process only."""
    if feedback not in FEEDBACKS:
        raise ScenarioError(f"unknown feedback {feedback!r}: choose one of {', '.join(FEEDBACKS)}")
    if shell not in SHELLS:
        raise ScenarioError(f"unknown shell {shell!r}: choose one of {', '.join(SHELLS)}")
    fs = scenario_setup(name, vehicle, sets, duration, faults)     # faults: sitl.faults text forms (--fault)
    v, e, sc, rest, values = fs.v, fs.e, fs.sc, fs.rest, fs.values
    model = HoverModel.load(vehicle)
    base = default_gains(controller, vehicle) if gains is None else gains
    ctrl = make_controller(controller, model, override_gains(base, gain_sets))
    extra: dict = {}
    ekf_params = None
    if ekf:
        from autopilot.estimation import EkfParamError, EkfParams

        if shell != "inprocess" or feedback != "ekf":
            raise ScenarioError("EKF parameter overrides need --feedback ekf and the in-process shell")
        try:
            ekf_params = EkfParams().replace(**{k: float(v) for k, v in ekf.items()})
        except (EkfParamError, TypeError, ValueError) as exc:
            raise ScenarioError(str(exc)) from None
    if shell == "lockstep":
        if gains is not None:
            raise ScenarioError("the lockstep shell takes gain overrides as --gain LOOP.FIELD=VALUE only")
        from ..launch import fly_lockstep

        log, core_landed, extra = fly_lockstep(fs, controller, seed, feedback, sets or [], gain_sets or [],
                                               tlog_dir)
    else:
        sensors = SensorSuite(fs.sensor_params, seed, v) if feedback == "ekf" else None
        core = build_core(model, ctrl, TrajectoryGuidance(sc.trajectory, sc.land_at), feedback, ekf_params)
        estimator = core.estimator
        nav_rec = None
        if estimator is not None:
            core.guidance = TimeFaultLanding(core.guidance, estimator, rest)
            from autopilot.estimation.record import FilterRecord

            nav_rec = FilterRecord()          # every input, fusion and the state at 20 Hz (reads only)
            estimator.attach_record(nav_rec)
        runner = InProcessRunner(v, e, core, seed=seed, u0=fs.u0, sensors=sensors)
        if fs.faults:
            from ..faults import FaultInjector

            runner.side.faults = FaultInjector(fs.faults, seed, fs.sensor_params)
        log = runner.run(fs.x0, sc.duration, on_ground=fs.on_ground)
        core_landed = core.landed
        if estimator is not None:
            extra["innovation_rejects"] = innovation_rejects(estimator)
            extra.update(nav_figures(log, nav_rec, estimator))
            if log_path:
                extra["nav_record"] = str(nav_rec.save(nav_record_path(log_path), {
                    "truth_t": log.t, "truth_state": log.state[:, 0:13]}))
            tc = estimator.status.time_checks
            if tc.fault:       # (only then: the lockstep shell's JSON is the same key for key otherwise)
                extra["camera_time_fault"] = {"reason": tc.fault_reason, "t_s": tc.fault_t_us * 1e-6,
                                              "landing_from_s": core.guidance.fault_t}
    # landed: flew, then came to rest on the ground (a vehicle that never took off did not land)
    left_ground = bool(log.state[:, 2].min() < rest - 0.1)
    landed = {"latched": sc.land_at is not None and core_landed and left_ground}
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
        **({"ekf_overrides": dict(ekf)} if ekf else {}),
        "feedback": feedback,
        "shell": shell,
    }
    if feedback == "ekf":
        out.update(est_metrics(log))
    out.update(extra)
    warn = []
    if out["saturation_fraction"] > 0.2:
        warn.append(f"actuators at a limit in {100 * out['saturation_fraction']:.0f} % of the control steps: "
                    "the vehicle lacks control authority here")
    if sc.start == "ground" and not left_ground:
        warn.append("the vehicle never left the ground")
    elif sc.land_at is not None and not landed["latched"] and log.stable:
        warn.append("the vehicle did not land by the end of the scenario")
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

