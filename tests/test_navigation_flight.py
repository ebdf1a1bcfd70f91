"""The navigator flying the simulated helicopter: plant + flight core (truth feedback) + Navigator over the
in-process runner.  Commands are scripted at simulation times (what a GCS endpoint would call)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.core import FlightCore
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.hover_model import HoverModel
from autopilot.navigation import Navigator, NavParams
from autopilot.navigation.profile import Profile1D
from autopilot.vehicle_api import LandedState, MissionItem, Mode
from sitl import params as P
from sitl.plant import Plant
from sitl.runner import InProcessRunner

HOME = Home(*JEZERO_HOME)


class Script:
    """Guidance wrapper: runs ``(t, fn(nav))`` actions at their simulation times, then the navigator."""

    def __init__(self, nav, actions):
        self.nav = nav
        self.actions = sorted(actions, key=lambda a: a[0])
        self.i = 0
        self.results: list = []
        self.events: list = []
        self.modes: list = []

    def update(self, t, est, landed):
        while self.i < len(self.actions) and t >= self.actions[self.i][0]:
            self.results.append((t, self.actions[self.i][1](self.nav)))
            self.i += 1
        out = self.nav.update(t, est, landed)
        self.events.extend((t, e) for e in self.nav.drain_events())
        if not self.modes or self.modes[-1][1] != self.nav.mode:
            self.modes.append((t, self.nav.mode))
        return out

    def texts(self):
        return [e.text for _, e in self.events if e.kind == "statustext"]

    def kinds(self, kind):
        return [(t, e.seq) for t, e in self.events if e.kind == kind]


def fly(actions, duration, params=None):
    v, e = P.preset("ingenuity")
    plant = Plant(v, e)
    model = HoverModel.load("ingenuity")
    ctrl = make_controller("nonlinear", model, default_gains("nonlinear", "ingenuity"))
    core = FlightCore(model, ctrl, None, feedback="truth")
    nav = Navigator(core, params or NavParams(), HOME)
    script = Script(nav, actions)
    core.guidance = script
    log = InProcessRunner(v, e, core, seed=0).run(plant.resting_state(), duration, on_ground=True)
    assert log.stable, log.reason
    return nav, script, log


def glob(seq, cmd, n=0.0, e=0.0, h=0.0, frame=3, **kw):
    """A global-frame item at NED (n, e) from home, height h (relative frame) or absolute (frame 0)."""
    lat, lon, alt = HOME.to_geodetic(n, e, -h)
    z = alt if frame in (0, 5) else h
    return MissionItem(seq=seq, frame=frame, command=cmd, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                       z=z, **kw)


def do(seq, cmd, **kw):
    return MissionItem(seq=seq, frame=2, command=cmd, **kw)


def at(log, t):
    return log.state[int(np.searchsorted(log.t, t)), :3]


def test_auto_mission_wpl_style_reaches_every_waypoint_and_lands_on_the_last():
    # QGC WPL / MAVProxy layout: home at seq 0 (skipped), takeoff, 4 waypoints (one with a hold), land
    wps = [(8.0, 0.0, 3.0), (8.0, 8.0, 4.0), (0.0, 8.0, 3.0), (4.0, 4.0, 3.0)]
    items = [glob(0, 16, 0.0, 0.0, 0.0, frame=0, current=1), MissionItem(seq=1, frame=3, command=22, z=3.0)]
    for i, (n, e, h) in enumerate(wps):
        items.append(glob(2 + i, 16, n, e, h, param1=2.0 if i == 1 else 0.0))
    items.append(MissionItem(seq=6, frame=3, command=21))          # land here (lat/lon 0)
    acts = [(0.1, lambda nav: nav.set_mission(items)), (0.3, lambda nav: nav.arm()),
            (0.5, lambda nav: nav.set_mode(Mode.AUTO))]
    nav, sc, log = fly(acts, 70.0)
    assert [r for _, r in sc.results] == [(0, ""), (0, ""), (0, "")]
    reached = [s for _, s in sc.kinds("item_reached")]
    assert reached == [1, 2, 3, 4, 5, 6]                            # seq 0 (home) skipped
    assert [s for _, s in sc.kinds("mission_current")] == [1, 2, 3, 4, 5, 6]
    for rec in nav.reach_log:
        if rec["seq"] in (2, 3, 4, 5):
            n, e, h = wps[rec["seq"] - 2]
            x = at(log, rec["t"])
            assert math.hypot(x[0] - n, x[1] - e) < 0.5, rec            # the truth, at the reach event
            assert abs(-x[2] - h) < 0.5
            assert rec["error_m"] < 0.3
    t = {s: t for t, s in sc.kinds("item_reached")}
    leg = Profile1D(8.0, NavParams().wp_speed, NavParams().wp_accel).duration
    assert 2.0 + leg - 0.05 < t[4] - t[3] < 2.0 + leg + 1.0            # held 2 s at seq 3 before leaving
    assert not nav.armed and not nav.core.armed
    assert nav.status().landed_state == LandedState.ON_GROUND
    assert nav.status().mission_state == 5
    x = log.state[-1]
    assert math.hypot(x[0] - 4.0, x[1] - 4.0) < 0.5                    # landed on the last point
    assert x[2] > -0.25                                                 # on its legs
    assert "Landed: touchdown detected, disarming" in sc.texts()
    # spin-up: idle on the ground for TKOFF_SPINUP after arming before lift-off
    lift = log.t[np.argmax(log.state[:, 2] < log.state[0, 2] - 0.05)]
    assert lift > 0.3 + NavParams().takeoff_spinup
    # battery: ~350 W hover draws ~1 %/1.7 s of the 16.6 Wh flight charge
    st = nav.status()
    assert 15.0 < 100.0 - st.battery_remaining_pct < 50.0
    assert 21.0 < st.battery_voltage_v < 25.2


def test_mavsdk_style_seq0_waypoint_is_flown_with_implicit_takeoff_speed_change_and_jump():
    # MAVSDK: first waypoint is seq 0 (airborne), each waypoint followed by DO_CHANGE_SPEED; no takeoff item
    items = [glob(0, 16, 0.0, 0.0, 2.5, frame=6, param2=0.3, param4=math.nan),
             do(1, 178, param2=1.0),
             glob(2, 16, 6.0, 0.0, 2.5, frame=6),
             glob(3, 16, 6.0, 3.0, 2.5, frame=6),
             do(4, 177, param1=2, param2=1),                # fly 2, 3 once more
             MissionItem(seq=5, frame=6, command=21, x=int(round(HOME.to_geodetic(3.0, 0.0, 0)[0] * 1e7)),
                         y=int(round(HOME.to_geodetic(3.0, 0.0, 0)[1] * 1e7)))]
    acts = [(0.1, lambda nav: nav.set_mission(items)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.start_mission())]
    nav, sc, log = fly(acts, 70.0)
    reached = [s for _, s in sc.kinds("item_reached")]
    assert reached == [0, 1, 2, 3, 2, 3, 4, 5]
    t0 = {s: t for t, s in sc.kinds("item_reached")}[0]
    assert abs(-at(log, t0)[2] - 2.5) < 0.5                          # took off to the first waypoint's height
    # DO_CHANGE_SPEED 1 m/s: horizontal speed never above it after seq 1
    after = log.t > t0 + 0.5
    vh = np.hypot(np.gradient(log.state[after, 0], log.t[after]), np.gradient(log.state[after, 1], log.t[after]))
    assert 0.8 < vh.max() < 1.15
    x = log.state[-1]
    assert math.hypot(x[0] - 3.0, x[1]) < 0.5 and not nav.armed


def test_guided_takeoff_reposition_then_land_mode():
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(3.0)),
            (10.0, lambda nav: nav.reposition((4.0, -3.0, -3.5), math.radians(45.0))),
            (22.0, lambda nav: nav.set_mode(Mode.LAND))]
    nav, sc, log = fly(acts, 32.0)
    assert all(r.code == 0 for _, r in sc.results)
    x = at(log, 9.9)
    assert abs(-x[2] - 3.0) < 0.1 and math.hypot(x[0], x[1]) < 0.3
    x = at(log, 21.9)
    assert math.hypot(x[0] - 4.0, x[1] + 3.0) < 0.1 and abs(-x[2] - 3.5) < 0.1
    w, qx, qy, qz = log.state[int(np.searchsorted(log.t, 21.9)), 3:7]
    assert abs(math.degrees(math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))) - 45.0) < 3.0
    x = log.state[-1]
    assert math.hypot(x[0] - 4.0, x[1] + 3.0) < 0.3 and x[2] > -0.25 and not nav.armed
    # the final descent is at LAND_SPEED (fixed), touchdown detected on the estimate
    i = (log.state[:, 2] > -0.8) & (log.state[:, 2] < -0.4) & (log.t > 22.0)
    vz = np.gradient(log.state[:, 2], log.t)[i]
    assert abs(np.median(vz) - NavParams().land_speed) < 0.05


def test_rtl_climbs_to_rtl_alt_returns_home_and_lands():
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(2.0)),
            (8.0, lambda nav: nav.reposition((8.0, 2.0, -2.0), None)),
            (18.0, lambda nav: nav.return_to_launch())]
    nav, sc, log = fly(acts, 45.0)
    rtl = log.t > 18.0
    assert -log.state[rtl, 2].min() > NavParams().rtl_alt - 0.3           # climbed to RTL_ALT first
    x = log.state[-1]
    assert math.hypot(x[0], x[1]) < 0.5 and not nav.armed and nav.mode == Mode.RTL


def test_brake_stops_a_guided_velocity_and_holds():
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(2.0)),
            *[(7.0 + k, lambda nav: nav.set_position_target(None, (1.5, 0.0, 0.0), None)) for k in range(4)],
            (11.0, lambda nav: nav.set_mode(Mode.BRAKE))]
    nav, sc, log = fly(acts, 17.0)
    assert all(r.code == 0 for _, r in sc.results)
    vn = np.gradient(log.state[:, 0], log.t)
    assert abs(vn[int(np.searchsorted(log.t, 10.9))] - 1.5) < 0.1       # flew the velocity setpoint
    stop_d = 0.5 * 1.5 * 1.875 * 1.5 / NavParams().brake_accel            # the stop profile's distance
    x11, x17 = at(log, 11.0), log.state[-1]
    assert abs(x17[0] - x11[0] - stop_d) < 0.3
    assert abs(vn[-1]) < 0.03 and nav.mode == Mode.BRAKE and nav.armed     # (0.021 m/s: slow settling)


def test_failsafes_gcs_loss_in_guided_returns_and_battery_low_returns_in_loiter():
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(2.0)),
            (7.0, lambda nav: nav.reposition((5.0, 0.0, -2.0), None)),
            (14.0, lambda nav: nav.gcs_link(True))]
    nav, sc, log = fly(acts, 19.0)
    assert "Failsafe: GCS link lost: returning to launch" in sc.texts()
    assert (14.0, Mode.RTL) in [(round(t, 1), m) for t, m in sc.modes]
    assert nav.status().failsafe == "GCS link lost"
    # battery low: a small charge, a hold in LOITER -> RTL with the cause named
    params = NavParams(batt_capacity=80.0)
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(2.0)), (6.0, lambda nav: nav.set_mode(Mode.LOITER))]
    nav, sc, log = fly(acts, 20.0, params)
    low = [t for t, e in sc.events if e.kind == "statustext" and e.text.startswith("Failsafe: battery low")]
    assert low and "returning to launch" in [e.text for _, e in sc.events if e.kind == "statustext"
                                             and e.text.startswith("Failsafe: battery low")][0]
    assert Mode.RTL in [m for _, m in sc.modes]
    assert nav.status().battery_remaining_pct < params.batt_low_pct


def test_gcs_loss_in_auto_continues_and_fence_breach_returns():
    items = [MissionItem(seq=0, frame=3, command=22, z=2.0), glob(1, 16, 6.0, 0.0, 2.0), glob(2, 16, 0, 0, 2.0),
             MissionItem(seq=3, frame=3, command=21)]
    acts = [(0.1, lambda nav: nav.set_mission(items)), (0.2, lambda nav: nav.set_mode(Mode.AUTO)),
            (0.3, lambda nav: nav.arm()), (6.0, lambda nav: nav.gcs_link(True))]
    nav, sc, log = fly(acts, 30.0)
    assert "Failsafe: GCS link lost: continuing mission" in sc.texts()
    assert [s for _, s in sc.kinds("item_reached")] == [0, 1, 2, 3] and not nav.armed
    assert all(m == Mode.AUTO for t, m in sc.modes if t > 0.2)
    # fence: 3 m ceiling; a GUIDED climb at 0.5 m/s breaches it -> RTL, cause named
    params = NavParams(fence_alt_max=3.0, rtl_alt=2.0)
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(2.0)),
            (6.0, lambda nav: nav.set_position_target(None, (0.0, 0.0, -0.5), None))]
    nav, sc, log = fly(acts, 16.0, params)
    fence = [e.text for _, e in sc.events if e.kind == "statustext" and "geofence" in e.text]
    assert fence and "altitude" in fence[0] and "returning to launch" in fence[0]
    assert -log.state[:, 2].min() < 3.0 + 0.5 and nav.mode == Mode.RTL


@pytest.mark.slow
def test_battery_lasts_about_an_ingenuity_flight_in_hover():
    # hover from a GUIDED takeoff until the critical failsafe lands it: ~150 s of flight on a full charge
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
            (0.4, lambda nav: nav.takeoff(3.0))]
    nav, sc, log = fly(acts, 200.0, NavParams(fs_batt_enable=0.0))
    crit = [t for t, e in sc.events if e.kind == "statustext" and e.text.startswith("Failsafe: battery crit")]
    assert crit and 120.0 < crit[0] < 175.0
    assert not nav.armed
