"""Navigator logic without the plant: profiles, parameters, validation, pre-arm, failsafe decisions, battery.
A fake core records arm/disarm and takes a scripted state estimate (the vehicle does not move)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav

from autopilot.control.base import VehicleState
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.hover_model import HoverModel
from autopilot.navigation import FsAction, Navigator, NavParamError, NavParams
from autopilot.navigation import mission as M
from autopilot.navigation.battery import Battery
from autopilot.navigation.params import MAV_NAME_MAX, by_mav_name, describe
from autopilot.navigation.profile import SHAPE, Leg, Profile1D, Seek, Stop, VelocityTrack, YawMove
from autopilot.vehicle_api import LandedState, MissionItem, Mode

HOME = Home(*JEZERO_HOME)
REST_Z = -0.19


class FakeEstimator:
    def __init__(self):
        self.status = SimpleNamespace(healthy=True, aligned=True, reasons=(), on_ground=True, range=None,
                                      flow=None, ground=None)
        self.camera = True

    def set_camera_enabled(self, enabled):
        self.camera = enabled


class FakeCore:
    def __init__(self, estimator=None):
        self.model = HoverModel.load("ingenuity")
        self.armed = False
        self.record = SimpleNamespace(command=None)
        self.estimator = estimator
        self.feedback = "ekf" if estimator is not None else "truth"
        self.calls = []

    def arm(self):
        self.armed = True
        self.calls.append("arm")

    def disarm(self):
        self.armed = False
        self.calls.append("disarm")


def state(p=(0.0, 0.0, REST_Z), v=(0.0, 0.0, 0.0), q=(1.0, 0.0, 0.0, 0.0)):
    return VehicleState(np.array(p, float), np.array(v, float), np.array(q, float), np.zeros(3))


def make(params=None, estimator=None):
    core = FakeCore(estimator)
    nav = Navigator(core, params or NavParams(), HOME)
    nav.update(0.0, state(), True)
    return nav, core


def run(nav, t0, t1, st=None, dt=0.002):
    t = t0
    out = None
    while t < t1 - 1e-9:
        t += dt
        out = nav.update(t, st or state(), False)
    return out


def texts(nav):
    return [e.text for e in nav.drain_events() if e.kind == "statustext"]


def item(seq, cmd, frame=3, n=0.0, e=0.0, h=3.0, **kw):
    if frame == 1:
        return MissionItem(seq=seq, frame=1, command=cmd, x=int(n * 1e4), y=int(e * 1e4), z=-h, **kw)
    lat, lon, alt = HOME.to_geodetic(n, e, -h)
    return MissionItem(seq=seq, frame=frame, command=cmd, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)),
                       z=alt if frame in (0, 5) else h, **kw)


# ------------------------------------------------------------------ profiles
def test_leg_profile_limits_speed_and_acceleration_and_ends_at_rest():
    leg = Leg(1.0, (0, 0, -3), (30, 40, -3), 2.0, 1.0, 0.8, 0.5)
    ts = np.linspace(1.0, leg.t_end, 4001)
    s = [leg.at(t) for t in ts]
    v = np.array([x[1] for x in s])
    a = np.array([x[2] for x in s])
    assert np.max(np.linalg.norm(v, axis=1)) == pytest.approx(2.0, rel=1e-6)
    assert np.max(np.linalg.norm(a, axis=1)) == pytest.approx(0.5, rel=1e-3)
    p = np.array([x[0] for x in s])
    assert np.allclose(p[-1], (30, 40, -3)) and np.allclose(v[-1], 0) and np.allclose(v[0], 0)
    # velocity is the derivative of position, acceleration of velocity
    assert np.allclose(np.gradient(p[:, 0], ts), v[:, 0], atol=2e-3)
    assert np.allclose(np.gradient(v[:, 1], ts), a[:, 1], atol=2e-3)
    # a short leg flies slower: V = sqrt(A d / 1.875)
    short = Profile1D(1.0, 2.0, 0.5)
    assert short.v == pytest.approx(math.sqrt(0.5 * 1.0 / SHAPE))
    # climbs are limited by the climb speed
    up = Leg(0.0, (0, 0, 0), (0, 0, -10), 2.0, 1.0, 0.8, 0.5)
    assert max(abs(up.at(t)[1][2]) for t in np.linspace(0, up.t_end, 500)) == pytest.approx(1.0, rel=1e-6)


def test_stop_velocity_track_and_yaw():
    st = Stop(0.0, (0, 0, 0), (2.0, 0.0, 0.0), 1.0)
    assert st.end[0] == pytest.approx(0.5 * 2.0 * SHAPE * 2.0 / 1.0)
    assert st.at(st.t_end / 2)[1][0] == pytest.approx(1.0)
    vt = VelocityTrack(0.0, (0, 0, 0), (0, 0, 0), 0.5)
    vt.target = [1.0, 0.0, 0.0]
    for k in range(1, 1501):
        p, v, a = vt.at(k * 0.002)
    assert v[0] == pytest.approx(1.0) and p[0] == pytest.approx(2.0, abs=0.01)   # 1 s at 0.5 m/s^2 + 1 s
    y = YawMove(0.0, math.radians(170), math.radians(-170), math.radians(30))
    assert y.dy == pytest.approx(math.radians(20))                 # the short way across +-180
    assert (y.at(y.t_end) - math.radians(-170) + math.pi) % (2 * math.pi) - math.pi == pytest.approx(0, abs=1e-9)


def test_seek_reaches_a_moving_target_from_any_velocity_within_limits():
    sk = Seek(0.0, (0, 0, -3), (1.5, 0.0, 0.0), (-5.0, 2.0, -3.0), 2.0, 1.0, 0.8, 0.5)
    ts = np.arange(1, 20001) * 0.002
    out = []
    for t in ts:
        if abs(t - 10.0) < 1e-9:
            sk.set_target((-6.0, 3.0, -4.0))         # retargeted while moving
        out.append(sk.at(t))
    v = np.array([o[1] for o in out])
    a = np.array([o[2] for o in out])
    assert np.max(np.linalg.norm(a, axis=1)) <= 0.5 + 1e-9
    assert np.max(np.hypot(v[:, 0], v[:, 1])) <= 2.0 + 1e-9 and np.max(-v[:, 2]) <= 1.0 + 1e-9
    assert np.allclose(out[-1][0], (-6.0, 3.0, -4.0), atol=1e-3) and sk.arrived


# ------------------------------------------------------------------ parameters
def test_params_are_data_with_mav_names_and_ranges():
    d = describe()
    names = [v["mav_name"] for v in d.values()]
    assert len(set(names)) == len(names) and all(len(n) <= MAV_NAME_MAX for n in names)
    for v in d.values():
        assert v["min"] <= v["value"] <= v["max"] and v["units"] and v["source"]
    assert by_mav_name("WPNAV_SPEED") == "wp_speed"
    assert NavParams().set_mav("WP_RADIUS", 1.0).wp_radius == 1.0
    with pytest.raises(NavParamError, match="WPNAV_SPEED"):
        NavParams(wp_speed=50.0)
    with pytest.raises(NavParamError, match="whole number"):
        NavParams(fs_gcs_enable=1.5)
    with pytest.raises(NavParamError, match="BATT_CRT_PCT"):
        NavParams(batt_crit_pct=30.0, batt_low_pct=20.0)
    with pytest.raises(NavParamError, match="unknown"):
        NavParams().set_mav("NOPE", 1.0)
    # the hover energy budget lasts about an Ingenuity flight (90-170 s)
    p = NavParams()
    hover_s = p.batt_capacity * 3.6 * p.batt_cells * 3.6 / p.batt_p_hover
    assert 90.0 <= hover_s <= 175.0


def test_set_params_at_run_time():
    nav, _ = make()
    nav.set_params(NavParams(wp_speed=3.0))
    assert nav.status().speed_mps == 3.0
    with pytest.raises(TypeError):
        nav.set_params({"wp_speed": 1.0})


# ------------------------------------------------------------------ validation
def test_result_codes_match_mavlink():
    assert (M.UNSUPPORTED_FRAME, M.UNSUPPORTED, M.INVALID_PARAM1, M.INVALID_PARAM5_X, M.INVALID_PARAM6_Y,
            M.INVALID_PARAM7, M.INVALID_SEQUENCE) == (
        mav.MAV_MISSION_UNSUPPORTED_FRAME, mav.MAV_MISSION_UNSUPPORTED, mav.MAV_MISSION_INVALID_PARAM1,
        mav.MAV_MISSION_INVALID_PARAM5_X, mav.MAV_MISSION_INVALID_PARAM6_Y, mav.MAV_MISSION_INVALID_PARAM7,
        mav.MAV_MISSION_INVALID_SEQUENCE)
    assert (M.NAV_WAYPOINT, M.NAV_LOITER_TIME, M.NAV_RETURN_TO_LAUNCH, M.NAV_LAND, M.NAV_TAKEOFF, M.DO_JUMP,
            M.DO_CHANGE_SPEED) == (mav.MAV_CMD_NAV_WAYPOINT, mav.MAV_CMD_NAV_LOITER_TIME,
                                   mav.MAV_CMD_NAV_RETURN_TO_LAUNCH, mav.MAV_CMD_NAV_LAND, mav.MAV_CMD_NAV_TAKEOFF,
                                   mav.MAV_CMD_DO_JUMP, mav.MAV_CMD_DO_CHANGE_SPEED)


@pytest.mark.parametrize("it, code, words", [
    (item(1, 16), 0, ""),
    (item(1, 16, frame=6), 0, ""),
    (item(1, 16, frame=0), 0, ""),
    (item(1, 16, frame=1, n=5, e=5), 0, ""),
    (item(1, 16, frame=10), 0, ""),
    (item(1, 31), 3, "unsupported"),                                # NAV_LOITER_TO_ALT
    (item(1, 16, frame=4), 2, "frame 4"),                           # LOCAL_ENU
    (item(1, 16, frame=8), 2, "frame 8"),
    (MissionItem(1, 3, 16, x=910_000_000, y=0, z=3.0), 10, "latitude"),
    (MissionItem(1, 3, 16, x=0, y=1_810_000_000, z=3.0), 11, "longitude"),
    (item(1, 16, h=40.0), 12, "FENCE_ALT_MAX"),
    (item(1, 16, h=-1.0), 12, "below"),
    (MissionItem(1, 3, 16, z=math.nan), 12, "not a number"),
    (item(1, 16, n=800.0), 10, "FENCE_RADIUS"),
    (item(1, 16, param1=-1.0), 6, "hold"),
    (item(1, 16, param2=-1.0), 7, "radius"),
    (item(1, 19, param1=math.nan), 6, "time"),
    (item(1, 22, h=0.0), 12, "takeoff"),
    (MissionItem(1, 2, 178, param2=25.0), 0, ""),                    # above NAV_VEL_MAX_XY: clamped when flown
    (MissionItem(1, 2, 178, param2=0.0), 7, "speed"),
    (MissionItem(1, 2, 178, param2=-3.0), 7, "speed"),
    (MissionItem(1, 2, 178, param2=-1.0), 0, ""),                    # -1: unchanged
    (MissionItem(1, 2, 178, param2=math.nan), 0, ""),
    (MissionItem(1, 2, 177, param1=1.5, param2=1), 6, "target"),
    (MissionItem(1, 2, 177, param1=0, param2=-2), 7, "repeat"),
    (MissionItem(1, 3, 21), 0, ""),
    (MissionItem(1, 2, 20), 0, ""),
    (MissionItem(1, 3, 5003, param1=50.0, mission_type=1), 0, ""),
    (MissionItem(0, 0, 5003, param1=0.0, mission_type=1), 0, ""),     # radius 0 at 0, 0: MAVSDK's "no circle"
    (MissionItem(0, 0, 5004, param1=-1.0, mission_type=1), 6, "radius"),
    (MissionItem(0, 0, 5000, x=item(0, 16).x, y=item(0, 16).y, mission_type=1), 0, ""),   # FENCE_RETURN_POINT
    (MissionItem(1, 3, 16, mission_type=1, z=3.0), 3, "not a fence item"),
    (MissionItem(1, 3, 5100, mission_type=2, z=3.0), 0, ""),
    (MissionItem(1, 3, 16, mission_type=7, z=3.0), 5, "type 7"),
])
def test_validate_item(it, code, words):
    nav, _ = make()
    r = nav.validate_item(it)
    assert r.code == code, r
    assert words.lower() in r.text.lower()


def test_set_mission_is_all_or_nothing_and_checks_sequence_and_jumps():
    nav, _ = make()
    good = [item(0, 22), item(1, 16, n=5), MissionItem(2, 3, 21)]
    assert nav.set_mission(good).code == 0
    bad = [item(0, 22), item(1, 16, n=5, h=99.0)]
    r = nav.set_mission(bad)
    assert r.code == 12 and "item 1" in r.text and nav.mission() == good
    assert nav.set_mission([item(0, 22), item(2, 16)]).code == 13
    assert nav.set_mission([item(0, 22), MissionItem(1, 2, 177, param1=1, param2=1)]).code == 6
    assert nav.set_mission([item(0, 22), MissionItem(1, 2, 177, param1=5, param2=1)]).code == 6
    assert nav.mission() == good
    assert nav.set_mission([]).code == 0 and nav.mission() == [] and nav.status().mission_state == 1


def test_seq0_rule_home_entry_skipped_airborne_first_waypoint_kept():
    p = NavParams()
    assert M.is_home_item(item(0, 16, frame=0, h=0.0), HOME, p)          # WPL home (absolute alt)
    assert M.is_home_item(item(0, 16, frame=3, n=30.0, h=0.0), HOME, p)   # home elsewhere, still ground level
    assert not M.is_home_item(item(0, 16, frame=3, h=2.5), HOME, p)       # MAVSDK first waypoint
    assert not M.is_home_item(item(1, 16, frame=0, h=0.0), HOME, p)       # only seq 0
    assert not M.is_home_item(item(0, 22, h=0.0), HOME, p)
    wpl_home = MissionItem(0, 0, 16, current=1, x=item(0, 16).x, y=item(0, 16).y, z=0.0)   # alt 0: 2569 m up
    assert M.is_home_item(wpl_home, HOME, p) and M.validate_item(wpl_home, HOME, p).code == 0
    assert not M.is_home_item(MissionItem(0, 6, 16, current=1, z=2.0), HOME, p)           # MAVSDK's first
    nav, _ = make()
    nav.drain_events()
    nav.set_mission([item(0, 16, frame=0, h=0.0), item(1, 22), MissionItem(2, 3, 21)])
    assert nav.status().mission_seq == 1
    assert [(e.kind, e.seq) for e in nav.drain_events()] == [("mission_current", 1)]
    assert nav.set_current(2).code == 0 and [e.seq for e in nav.drain_events()] == [2]
    assert nav.set_current(3).code == 2
    nav.set_mission([item(0, 16, h=2.5), MissionItem(1, 3, 21)])
    assert nav.status().mission_seq == 0


def test_fence_and_rally_stored_fence_zones_enforced():
    nav, _ = make()
    circle = [MissionItem(0, 3, 5003, param1=10.0, mission_type=1, x=item(0, 16).x, y=item(0, 16).y)]
    assert nav.set_mission(circle, 1).code == 0 and nav.mission(1) == circle
    assert nav.ex.fence.breach(3.0, 3.0) == "" and "circle" in nav.ex.fence.breach(12.0, 0.0)
    square = [MissionItem(i, 3, 5002, param1=4, mission_type=1, x=item(0, 16, n=n, e=e).x,
                          y=item(0, 16, n=n, e=e).y) for i, (n, e) in enumerate([(1, 1), (1, 3), (3, 3), (3, 1)])]
    assert nav.set_mission(square, 1).code == 0
    assert "exclusion" in nav.ex.fence.breach(2.0, 2.0) and nav.ex.fence.breach(5.0, 2.0) == ""
    assert nav.set_mission(square[:3], 1).code == 6                  # polygon with a vertex missing
    rally = [MissionItem(0, 3, 5100, mission_type=2, z=3.0)]
    assert nav.set_mission(rally, 2).code == 0 and nav.mission(2) == rally
    assert nav.set_mission(rally, 0).code == 5                       # type mismatch
    assert nav.reposition((2.0, 2.0, -3.0), None).code == 1          # not flying


# ------------------------------------------------------------------ modes, arming
def test_prearm_refusals_name_the_reason():
    est = FakeEstimator()
    nav, core = make(estimator=est)
    est.status = SimpleNamespace(healthy=False, aligned=False, reasons=("aligning",), on_ground=True,
                                 range=None, flow=None, ground=None)
    run(nav, 0.0, 0.2)
    r = nav.arm()
    assert r.code == 1 and r.text == "PreArm: estimator unhealthy (aligning)" and not core.armed
    est.status = SimpleNamespace(healthy=True, aligned=False, reasons=(), on_ground=True, range=None,
                                 flow=None, ground=None)
    run(nav, 0.2, 0.4)
    assert nav.arm().text == "PreArm: estimator not levelled yet"
    est.status = SimpleNamespace(healthy=True, aligned=True, reasons=(), on_ground=True, range=None,
                                 flow=None, ground=None)
    run(nav, 0.4, 0.6)
    nav.set_mode(Mode.RTL)
    assert nav.arm() == (2, "PreArm: mode RTL not armable")
    nav.set_mode(Mode.LOITER)
    assert nav.set_mode(Mode.AUTO).code == 2                          # no mission
    tilted = state(q=(math.cos(0.15), math.sin(0.15), 0.0, 0.0))       # 17 deg roll
    nav.update(0.7, tilted, True)
    assert "tilted 17 deg" in nav.arm().text
    nav.update(0.8, state(), True)
    nav.battery.consumed_mah = 0.6 * nav.params.batt_capacity
    r = nav.arm()
    assert r.code == 2 and "BATT_ARM_PCT" in r.text
    assert nav.arm(force=True).code == 0 and core.armed              # force skips the checks
    assert nav.status().armed and nav.status().landed_state == LandedState.ON_GROUND
    assert nav.set_mode(Mode.STABILIZE).code == 2


def test_arm_in_auto_starts_mission_after_spinup_and_disarm_refused_in_air():
    nav, core = make()
    nav.set_mission([item(0, 22, h=2.0), MissionItem(1, 3, 21)])
    assert nav.set_mode(Mode.AUTO).code == 0 and not core.armed       # AUTO while disarmed: allowed
    assert nav.arm().code == 0 and core.armed
    assert run(nav, 0.0, 1.0).setpoint is None                        # spin-up: idle on the ground
    assert nav.status().landed_state == LandedState.TAKEOFF
    out = run(nav, 1.0, NavParams().takeoff_spinup + 0.1)
    assert out.setpoint is not None and out.setpoint.velocity[2] < 0  # climbing, boost feed-forward
    assert out.setpoint.acceleration[2] < 0 and not out.landing
    r = nav.disarm()
    assert r.code == 2 and "in the air" in r.text and core.armed
    assert nav.disarm(force=True).code == 0 and not core.armed


def test_navigator_owns_arming_of_a_core_reset_armed():
    nav, core = make()
    core.armed = True                                      # e.g. a runner that resets the core armed
    nav.update(0.01, state(), True)
    assert not core.armed


def test_guided_commands_need_flight_and_guided_mode():
    nav, core = make()
    assert nav.takeoff(3.0).code == 2                                  # not armed
    nav.arm()
    assert nav.set_position_target((1, 0, -3), None, None).code == 2   # not GUIDED
    nav.set_mode(Mode.GUIDED)
    assert nav.set_position_target((1, 0, -3), None, None).code == 0   # on the ground: takes off for it
    assert [k.kind for k in nav.tasks] == ["takeoff", "seek"]
    nav.tasks.clear()
    assert nav.takeoff(31.0).code == 2                                 # above the fence
    assert nav.takeoff(math.nan).code == 0                             # NaN: TKOFF_ALT
    assert nav.tasks[0].target[2] == pytest.approx(-NavParams().takeoff_alt)
    assert nav.change_speed(25.0).code == 0 and nav.speed == NavParams().vel_max_xy      # clamped to the limit
    assert nav.change_speed(0.0).code == 2 and nav.change_speed(-2.0).code == 2
    assert nav.change_speed(3.0).code == 0 and nav.speed == 3.0
    assert nav.land().code == 0 and not core.armed                     # on the ground: land = disarm


# ------------------------------------------------------------------ failsafes (decision and announcement)
def _flying(params=None, estimator=None, mode=Mode.GUIDED):
    nav, core = make(params, estimator)
    nav.set_mode(mode)
    nav.arm()
    nav.takeoff(3.0)
    run(nav, 0.0, NavParams().takeoff_spinup + 0.2)
    assert nav.flying
    nav.drain_events()
    return nav, core


@pytest.mark.parametrize("action, mode, text", [
    (3, Mode.RTL, "Failsafe: GCS link lost: returning to launch"),
    (1, Mode.LAND, "Failsafe: GCS link lost: landing"),
    (0, Mode.GUIDED, "Failsafe: GCS link lost: no action (disabled)"),
])
def test_gcs_failsafe_actions(action, mode, text):
    nav, _ = _flying(NavParams(fs_gcs_enable=float(action)))
    nav.gcs_link(True)
    run(nav, 2.2, 2.3)
    assert nav.mode == mode and text in texts(nav)
    nav.gcs_link(False)
    run(nav, 2.3, 2.4)
    assert "GCS link regained" in texts(nav) and nav.status().failsafe == ""


def test_gcs_loss_on_the_ground_disarms():
    nav, core = make()
    nav.arm()
    nav.gcs_link(True)
    run(nav, 0.0, 0.1)
    assert not core.armed and "Failsafe: GCS link lost: disarming on the ground" in texts(nav)


def test_estimator_failsafe_lands_after_a_second_unhealthy():
    est = FakeEstimator()
    nav, _ = _flying(estimator=est)
    est.status = SimpleNamespace(healthy=False, aligned=True, reasons=("flow",), on_ground=False, range=None,
                                 flow=None, ground=None)
    run(nav, 2.2, 2.2 + 0.8)
    assert nav.mode == Mode.GUIDED
    run(nav, 3.0, 3.5)
    assert nav.mode == Mode.LAND
    assert "Failsafe: estimator unhealthy (flow): landing" in texts(nav)
    assert nav.status().ekf_healthy is False


def test_battery_failsafes_low_then_critical():
    nav, _ = _flying()
    nav.battery.consumed_mah = 0.76 * nav.params.batt_capacity
    run(nav, 2.2, 2.3)
    assert nav.mode == Mode.RTL and any(t.startswith("Failsafe: battery low 2") for t in texts(nav))
    nav.battery.consumed_mah = 0.91 * nav.params.batt_capacity
    run(nav, 2.3, 2.4)
    assert nav.mode == Mode.LAND and any(t.startswith("Failsafe: battery critical") for t in texts(nav))


def test_landing_switches_camera_off_in_the_final_descent():
    est = FakeEstimator()
    nav, _ = _flying(estimator=est)
    nav.set_mode(Mode.LAND)
    run(nav, 2.2, 2.3, st=state(p=(0, 0, -3.0)))
    assert est.camera
    run(nav, 2.3, 2.4, st=state(p=(0, 0, REST_Z - 0.5)))
    assert not est.camera and nav.status().landed_state == LandedState.LANDING
    assert nav.status().extra["camera_enabled"] is False


def test_battery_model_voltage_and_hover_current():
    b = Battery(NavParams())
    assert b.voltage_v == pytest.approx(25.2)
    p = b.power(True, 1.0)
    assert p == pytest.approx(350.0)
    b.step(1.0, p)
    assert 14.0 < b.current_a < 16.0 and b.voltage_v < 25.2
    b.step(60.0, p)
    assert 60.0 < b.remaining_pct() < 70.0
    assert b.power(False, None) == NavParams().batt_p_avionics
    assert b.power(True, 1.2) > p > b.power(True, None)
    assert FsAction(2) == FsAction.RTL


# ------------------------------------------------------------------ wiring facts the GCS endpoint consumes
def test_home_event_once_and_home_in_the_status():
    core = FakeCore(None)
    nav = Navigator(core, NavParams(), HOME)
    nav.update(0.0, state(), True)
    nav.update(0.002, state(), True)
    kinds = [e.kind for e in nav.drain_events()]
    assert kinds.count("home") == 1
    assert nav.status().extra["home"] is HOME


def test_geofence_bit_present_enabled_with_fence_enable_unhealthy_on_breach():
    fence = 0x100000          # MAV_SYS_STATUS_GEOFENCE
    nav, _ = _flying(NavParams(fence_alt_max=3.5, fence_action=0.0))
    st = nav.status()
    assert st.sensors_present & fence and st.sensors_enabled & fence and st.sensors_health & fence
    run(nav, 2.2, 2.4, st=state(p=(0.0, 0.0, -4.0)))         # 4 m up: above FENCE_ALT_MAX 3.5 m
    assert any("geofence" in t for t in texts(nav))
    st = nav.status()
    assert st.sensors_present & fence and not st.sensors_health & fence
    off, _ = make(NavParams(fence_enable=0.0))
    st = off.status()
    assert st.sensors_present & fence and not st.sensors_enabled & fence


def test_nav_delay_holds_then_reports_reached():
    """MAVSDK follows a MissionItem's loiter time with MAV_CMD_NAV_DELAY (93, frame 2, p1 seconds, p2-p4
    -1): validated, held for p1 s at the current point, reported reached; a time-of-day delay is refused."""
    nav, _ = make()
    ok = MissionItem(seq=2, frame=2, command=93, param1=1.5, param2=-1, param3=-1, param4=-1)
    assert nav.validate_item(ok).code == 0
    assert nav.validate_item(MissionItem(seq=2, frame=2, command=93, param1=-1, param2=10)).code == 6
    mission = [item(0, 22, h=3.0), item(1, 16, n=0.0, e=0.0, h=3.0, param2=0.5), ok,
               item(3, 16, n=0.0, e=0.0, h=3.0)]
    assert nav.set_mission(mission).code == 0
    nav, _ = _flying(mode=Mode.GUIDED)
    assert nav.set_mission(mission).code == 0
    assert nav.set_mode(Mode.AUTO).code == 0
    t, reached = 2.2, {}
    st = state(p=(0.0, 0.0, REST_Z - 3.0))
    while t < 30.0 and 3 not in reached:
        t += 0.002
        nav.update(t, st, False)
        for e in nav.drain_events():
            if e.kind == "item_reached":
                reached.setdefault(e.seq, t)
    assert 2 in reached and 3 in reached, reached
    assert reached[2] - reached[1] >= 1.5 - 0.01
