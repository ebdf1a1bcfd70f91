"""Closed-loop flights with the navigation filter in the loop, for the estimation tests.

``fly`` assembles the in-process shell exactly as ``sitl.scenarios.run.run_scenario`` does (scenario setup,
sensors, ``build_core`` with ``feedback="ekf"``, ``InProcessRunner``) and additionally samples the filter's
``EstimatorStatus`` every ``status_every_s`` of simulation time (the flight software's own status, read
between control steps; it does not change the flight).  Figures come from the same ``metrics`` /
``est_metrics`` functions the scenario JSON uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.estimation import EkfParams
from autopilot.hil_link import build_core
from autopilot.hover_model import HoverModel
from autopilot.navigation.planned import planned_guidance
from sitl.plant import quat_to_dcm_batch, tilt_angle
from sitl.runner import InProcessRunner
from sitl.scenarios.run import est_metrics, innovation_rejects, metrics, scenario_setup
from sitl.sensors import SensorSuite


@dataclass
class EkfFlight:
    figures: dict               # metrics + est_metrics + innovation_rejects, as in the scenario JSON
    log: object                 # sitl.runner.FlightLog (truth, reference, estimate)
    status_t: np.ndarray        # s
    statuses: list              # EstimatorStatus at status_t
    landed: bool
    landing_from_s: float | None   # the time-fault landing started (None: flew the scenario)
    camera_time_fault: dict | None = None   # the failsafe's account (PlannedFlight.report), as in the JSON

    def status_at(self, t: float):
        return self.statuses[min(int(np.searchsorted(self.status_t, t)), len(self.statuses) - 1)]

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.log.t >= t0) & (self.log.t < t1)

    def tilt_deg(self) -> np.ndarray:
        return np.degrees(tilt_angle(self.log.state[:, 3:7]))

    def est_pos_err(self) -> np.ndarray:
        return np.linalg.norm(self.log.est[:, 0:3] - self.log.state[:, 0:3], axis=1)

    def est_vel_err(self) -> np.ndarray:
        x = self.log.state
        R = quat_to_dcm_batch(x[:, 3:7])
        v = np.einsum("nij,nj->ni", R, x[:, 7:10])
        return np.linalg.norm(self.log.est[:, 3:6] - v, axis=1)

    def rate_rms(self, t0: float, t1: float) -> float:
        """RMS roll/pitch body rate (rad/s) of the true vehicle over [t0, t1)."""
        w = self.window(t0, t1)
        return float(np.sqrt(np.mean(np.sum(self.log.state[w, 10:12] ** 2, axis=1))))


def fly(name: str, seed: int = 0, sets: list[str] | None = None, ekf: dict | None = None,
        duration: float | None = None, status_every_s: float = 0.1, controller: str = "nonlinear") -> EkfFlight:
    fs = scenario_setup(name, "ingenuity", sets, duration)
    model = HoverModel.load("ingenuity")
    ctrl = make_controller(controller, model, default_gains(controller, "ingenuity"))
    params = EkfParams().replace(**ekf) if ekf else None
    core = build_core(model, ctrl, None, "ekf", params)
    core.guidance = planned_guidance(core, fs.sc.trajectory, fs.sc.land_at)    # as run_scenario (both shells)
    est = core.estimator
    every_us = int(round(status_every_s * 1e6))
    ts: list[float] = []
    sts: list = []
    step = core.step

    def stepped(t_us, samples, truth=None):
        out = step(t_us, samples, truth)
        if t_us % every_us == 0:
            ts.append(t_us * 1e-6)
            sts.append(est.status)
        return out

    core.step = stepped
    sensors = SensorSuite(fs.sensor_params, seed, fs.v)
    runner = InProcessRunner(fs.v, fs.e, core, seed=seed, u0=fs.u0, sensors=sensors)
    log = runner.run(fs.x0, fs.sc.duration, on_ground=fs.on_ground)
    fig = {**metrics(log, fs.sc, fs.e), **est_metrics(log), "innovation_rejects": innovation_rejects(est),
           "stable": bool(log.stable)}
    left = bool(log.state[:, 2].min() < fs.rest - 0.1)
    rep = core.guidance.report()
    return EkfFlight(fig, log, np.array(ts), sts, bool(core.landed and left),
                     None if rep is None else rep["landing_from_s"], rep)
