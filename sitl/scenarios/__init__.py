"""The thesis experiments as named, seeded scenarios for the in-process runner.

References are NED positions (m) of the centre of mass plus yaw (rad).  ``hover-steps`` and
``large-steps`` use true steps (the response to a step is what overshoot and settling mean);
``complex-gust`` uses a smooth reference: minimum-jerk segments (position, velocity and acceleration
continuous, zero at each waypoint) between holds, peak speed <= 3.2 m/s, so that tracking error is
meaningful.  Its gust is the thesis's: 10 m/s horizontal (toward north, the x axis), 3 s, at t = 42 s,
during the return leg.  ``flight6`` replays Ingenuity's sixth flight (scaled) with its camera timestamp
fault, ``flight53`` Ingenuity's 53rd (scaled) with its vision/IMU desync: fly them with ``--feedback ekf`` (the
faults live in the camera pipeline; the flight software's response is the navigator's camera-time failsafe,
``autopilot.navigation.planned``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot.guidance.trajectory import AXES, Move, Segment, Trajectory

__all__ = ["AXES", "FLIGHT53_DESYNC_AT_S", "FLIGHT6_FAULT_AT_S", "Move", "NAMES", "Scenario", "Segment", "Trajectory", "build"]


@dataclass
class Scenario:
    name: str
    description: str
    duration: float
    start: str                      # "hover" (trimmed, at start altitude) or "ground"
    start_altitude: float
    trajectory: Trajectory
    env_defaults: dict = field(default_factory=dict)  # applied unless --set overrides them
    land_at: float | None = None    # reference reaches the ground here (then idle once down)
    faults: tuple = ()              # sitl.faults entries ({"kind", "start_s", "duration_s", NAME: VALUE} or text)


def _steps(start, steps) -> Trajectory:
    """steps: list of (t, axis index, delta)."""
    cur = np.asarray(start, dtype=float)
    segs = []
    for t, k, delta in steps:
        new = cur.copy()
        new[k] += delta
        segs.append(Segment(t, t, cur, new, "step"))
        cur = new
    return Trajectory(start, segs)


def _path(start, waypoints) -> Trajectory:
    """waypoints: list of (t0, t1, [n, e, d, yaw]) minimum-jerk moves from the previous point."""
    cur = np.asarray(start, dtype=float)
    segs = []
    for t0, t1, wp in waypoints:
        wp = np.asarray(wp, dtype=float)
        segs.append(Segment(t0, t1, cur, wp, "minjerk"))
        cur = wp
    return Trajectory(start, segs)


def build(name: str, rest_d: float) -> Scenario:
    """The named scenario; ``rest_d`` is the NED z of the centre of mass when resting on the ground."""
    h0 = 3.0
    if name == "hover-steps":
        start = [0.0, 0.0, -h0, 0.0]
        traj = _steps(start, [(2.0, 0, 1.0), (12.0, 1, 1.0), (22.0, 2, -1.0), (32.0, 3, math.radians(10.0))])
        return Scenario(name, "from hover at 3 m: 1 m north, 1 m east, 1 m up, 10 deg yaw, one at a time",
                        42.0, "hover", h0, traj)
    if name == "large-steps":
        start = [0.0, 0.0, -h0, 0.0]
        traj = _steps(start, [(2.0, 0, 10.0), (22.0, 1, 10.0), (42.0, 2, -5.0)])
        return Scenario(name, "from hover at 3 m: 10 m north, 10 m east, 5 m up", 62.0, "hover", h0, traj)
    if name == "complex-gust":
        g = rest_d
        start = [0.0, 0.0, g, 0.0]
        traj = _path(start, [
            (2.0, 8.0, [0.0, 0.0, -h0, 0.0]),        # take off and climb to 3 m
            (10.0, 22.0, [0.0, 20.0, -h0, 0.0]),     # 20 m lateral (east)
            (24.0, 32.0, [10.0, 20.0, -h0, 0.0]),    # 10 m longitudinal (north)
            (36.0, 51.0, [0.0, 0.0, -h0, 0.0]),      # return to the start (gust at 42-45 s)
            (54.0, 62.0, [0.0, 0.0, g, 0.0]),        # descend to touchdown (resting height)
        ])
        return Scenario(name, "take off, climb to 3 m, 20 m east, 10 m north, return, land; "
                        "10 m/s gust toward north for 3 s at t = 42 s", 66.0, "ground", 0.0, traj,
                        env_defaults={"gust_speed": 10.0, "gust_direction": 0.0, "gust_start": 42.0,
                                      "gust_duration": 3.0},
                        land_at=62.0)
    if name == "flight6":
        # Ingenuity's sixth flight (../shared/reference/ingenuity-data.md, in-flight anomalies), scaled to fit:
        # plan 10 m up, 150 m south-west at 4 m/s, 15 m south, 50 m north-east, land; here 10 m up, 40 m
        # south-west (peak 3.75 m/s), 10 m south, 20 m north-east, land.  Flight 6 lost a frame about 54 s
        # in (during the long leg, ~40 % of the flight); here at 20 s, mid-leg at speed.  From then on every
        # frame carries the previous frame's stamp (the sensors' cam_timestamp_fault_at_s).
        g = rest_d
        h6 = 10.0
        sw = 40.0 / math.sqrt(2.0)
        start = [0.0, 0.0, g, 0.0]
        ne = 20.0 / math.sqrt(2.0)
        end = [-sw - 10.0 + ne, -sw + ne]
        # leg durations keep the peak acceleration near 0.6 m/s^2 (about 9 deg of tilt on Mars), so that an
        # oscillation stands out against the manoeuvres
        traj = _path(start, [
            (2.0, 9.0, [0.0, 0.0, -h6, 0.0]),                     # climb to 10 m
            (10.0, 30.0, [-sw, -sw, -h6, 0.0]),                   # 40 m south-west
            (32.0, 42.0, [-sw - 10.0, -sw, -h6, 0.0]),            # 10 m south
            (44.0, 58.0, [end[0], end[1], -h6, 0.0]),             # 20 m north-east
            (60.0, 70.0, [end[0], end[1], g, 0.0]),               # land
        ])
        return Scenario(name, "Flight 6 scaled: 10 m up, 40 m south-west, 10 m south, 20 m north-east, land; "
                        "a camera frame lost at t = 20 s and every later frame stamped one frame late", 74.0,
                        "ground", 0.0, traj, env_defaults={"cam_timestamp_fault_at_s": FLIGHT6_FAULT_AT_S},
                        land_at=70.0)
    if name == "flight53":
        # Ingenuity's 53rd flight (../shared/reference/ingenuity-data.md, in-flight anomalies), scaled to keep CI
        # short: plan 203 m north in about 137 s at up to 2.5 m/s; images and IMU fell out of sync and the
        # flight software landed at once after 142.5 m (70 % of the way) and 74.9 s.  Here 10 m up, 40 m north
        # in 30 s (minimum jerk: peak 2.5 m/s), land; the camera clock drifts from the IMU's from t = 28 s
        # (68 % of the leg, 27 m north, at 2.2 m/s): the sensors' cam_desync_at_s at cam_desync_rate.
        g = rest_d
        h53 = 10.0
        start = [0.0, 0.0, g, 0.0]
        traj = _path(start, [
            (2.0, 9.0, [0.0, 0.0, -h53, 0.0]),                    # climb to 10 m
            (10.0, 40.0, [40.0, 0.0, -h53, 0.0]),                 # 40 m north, up to 2.5 m/s
            (42.0, 52.0, [40.0, 0.0, g, 0.0]),                    # land (the plan)
        ])
        return Scenario(name, "Flight 53 scaled: 10 m up, 40 m north at up to 2.5 m/s, land; navigation-camera "
                        "stamps drift from the IMU clock from t = 28 s (images and IMU out of sync)", 56.0,
                        "ground", 0.0, traj, env_defaults={"cam_desync_at_s": FLIGHT53_DESYNC_AT_S},
                        land_at=52.0)
    raise KeyError(name)


FLIGHT6_FAULT_AT_S = 20.0   # s: the lost frame of the flight6 scenario
FLIGHT53_DESYNC_AT_S = 28.0  # s: the flight53 scenario's camera clock starts drifting from the IMU's
NAMES = ("hover-steps", "large-steps", "complex-gust", "flight6", "flight53")
