"""What MAVSDK-Python's published examples ask of the vehicle (it speaks as ArduCopter, so MAVSDK flies GUIDED,
Hold = LOITER, Mission = AUTO), at the navigator: goto during the takeoff (goto.py), a position target on the
ground as a landing (offboard_position_ned.py), a velocity-started takeoff that keeps climbing, velocity
reversals and streamed yaw (offboard_velocity_ned.py), mission speeds above the limit clamped (mission.py),
a 30 m plan within FENCE_ALT_MAX (mission_raw.py), MAVSDK's "no circle" and MAVProxy's return point in a fence
(geofence.py).  Stand-in navigator checks (scripted estimate) and in-process flights (plant + flight core,
truth feedback) of the parts that are about flight."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_guided_safety import GUIDED_2M, _stream, airborne
from test_navigation import HOME, REST_Z, item, make, run, state, texts
from test_navigation_flight import at, fly

from autopilot.navigation import NavParams
from autopilot.navigation import mission as M
from autopilot.navigation.params import describe
from autopilot.navigation.profile import VelocityTrack
from autopilot.navigation.tasks import GUIDED_JERK
from autopilot.vehicle_api import MissionItem, Mode

P0 = NavParams()


def _yaw(log):
    q = log.state[:, 3:7]
    return np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------ goto.py: a reposition during the takeoff
def test_reposition_during_the_takeoff_or_armed_on_the_ground_in_guided_is_flown_after_the_takeoff():
    nav, core = make()
    nav.set_mode(Mode.GUIDED)
    assert nav.reposition((0.0, -30.0, -20.0), None).code == 1              # disarmed: not yet
    nav.arm()
    assert nav.takeoff(2.0).code == 0
    run(nav, 0.0, 1.0)                                                       # spinning up (goto.py: sleep 1 s)
    assert nav.reposition((0.0, -30.0, -20.0), None).code == 0
    assert [k.kind for k in nav.tasks] == ["takeoff", "goto"]
    assert nav.tasks[0].target[2] == -20.0                                   # the takeoff climbs to the target
    assert nav.tasks[1].target == (0.0, -30.0, -20.0)
    assert any("reposition after the takeoff (to 20.0 m)" in s for s in texts(nav))
    assert nav.reposition((5.0, 0.0, -1.0), None).code == 0                  # lower: the takeoff keeps 20 m
    assert [k.kind for k in nav.tasks] == ["takeoff", "goto"] and nav.tasks[0].target[2] == -20.0
    assert nav.reposition((0.0, 0.0, 1.0), None).code == 2                   # a ground target stays refused
    # armed on the ground in GUIDED, nothing flying: takes off to the target's height, then goes
    nav, core = make()
    nav.set_mode(Mode.GUIDED)
    nav.arm()
    assert nav.reposition((10.0, 0.0, -4.0), None).code == 0
    assert [k.kind for k in nav.tasks] == ["takeoff", "goto"] and nav.tasks[0].target[2] == -4.0
    # armed on the ground in LOITER: not flying, not GUIDED: still refused
    nav, core = make()
    nav.arm()
    r = nav.reposition((10.0, 0.0, -4.0), None)
    assert r.code == 1 and "take off first" in r.text
    # AUTO's takeoff: GUIDED takes the takeoff over (no longer reported as the mission's item), then goes
    nav, core = make()
    assert nav.set_mission([item(0, 22, h=3.0), item(1, 16, n=5.0, h=3.0)]).code == 0
    nav.set_mode(Mode.AUTO)
    nav.arm()
    run(nav, 0.0, 0.5)
    assert nav.tasks[0].kind == "takeoff" and nav.tasks[0].seq == 0
    assert nav.reposition((0.0, 8.0, -6.0), None).code == 0
    assert nav.mode == Mode.GUIDED and [k.kind for k in nav.tasks] == ["takeoff", "goto"]
    assert nav.tasks[0].seq == -1 and nav.tasks[0].target[2] == -6.0


def test_flight_goto_after_lift_off_climbs_to_the_target_height_first_then_goes():
    # takeoff to 2 m; 2.6 s later (off the ground, climbing) a goto 3 m west at 3.5 m: the takeoff's climb goes
    # on to 3.5 m without stopping at 2 m, then the vehicle flies west at that height
    acts = GUIDED_2M + [(3.0, lambda nav: nav.reposition((0.0, -3.0, -3.5), None))]
    nav, sc, log = fly(acts, 14.0)
    assert sc.results[-1][1].code == 0
    h = -log.state[:, 2]
    assert h.max() < 3.8                                                    # no overshoot of the target height
    climbing = (log.t > 3.0) & (h < 3.0)
    assert np.abs(log.state[climbing, 1]).max() < 0.1                      # the takeoff first: straight up
    vz = np.gradient(h, log.t)
    assert vz[(log.t > 3.0) & (h > 1.8) & (h < 2.2)].min() > 0.5            # no stop at the takeoff's 2 m
    x = log.state[-1, :3]
    assert np.linalg.norm(x - (0.0, -3.0, -3.5)) < 0.15 and nav.armed and nav.mode == Mode.GUIDED
    assert any("reposition after the takeoff (to 3.5 m)" in s for s in sc.texts())


# ------------------------------------------------------------------ offboard_position_ned.py: z = 0 is a landing
def test_a_position_target_at_or_below_the_ground_is_a_landing_there_announced_once():
    for z in (0.0, 1.0):                          # on the ground, or far below it (the z = +1 m)
        nav, core, t = airborne()
        for k in range(20):                       # a 20 Hz stream of the same target
            r = nav.set_position_target((3.0, 0.0, z), None, math.pi)
            assert r.code == 0, r
            if k == 0:
                first = list(nav.tasks)
            run(nav, t, t + 0.05, state(p=(0.0, 0.0, -3.0)))
            t += 0.05
        assert [k.kind for k in nav.tasks] == ["goto", "land"] and nav.tasks[0] is first[0]
        assert nav.tasks[0].target == pytest.approx((3.0, 0.0, -3.0))       # there at the current height
        said = [s for s in texts(nav) if "clamped to a landing" in s]
        assert len(said) == 1 and "N 3.0 E 0.0" in said[0], said
    # another place on the ground: a new landing, announced; a target above the ground: the landing is off
    assert nav.set_position_target((6.0, 0.0, 0.0), None, None).code == 0
    assert nav.tasks[0].target[:2] == (6.0, 0.0) and len([s for s in texts(nav) if "clamped" in s]) == 1
    assert nav.set_position_target((6.0, 0.0, -3.0), None, None).code == 0
    assert [k.kind for k in nav.tasks] == ["seek"]
    # position + velocity (track) on the ground: the same landing
    assert nav.set_position_target((1.0, 1.0, 0.5), (0.5, 0.0, 0.0), None).code == 0
    assert [k.kind for k in nav.tasks] == ["goto", "land"]
    # during the spin-up (not yet off the ground) the takeoff is given up instead
    nav, core = make()
    nav.set_mode(Mode.GUIDED)
    nav.arm()
    assert nav.set_position_target((0.0, 0.0, -3.0), None, None).code == 0
    run(nav, 0.0, 0.5)
    assert nav.set_position_target((0.0, 0.0, 0.0), None, None).code == 0 and not nav.tasks
    assert any("takeoff cancelled" in s for s in texts(nav))


def test_flight_ground_target_stream_flies_there_lands_and_disarms():
    # offboard_position_ned.py's last leg: hovering at 2 m, (2, 0, 0) yaw 180 deg streamed at 20 Hz
    ground = _stream(7.0, 18.0, lambda nav: nav.set_position_target((2.0, 0.0, 0.0), None, math.pi))
    nav, sc, log = fly(GUIDED_2M + ground, 18.0)
    td = [t for t, e in sc.events if e.kind == "statustext" and "touchdown detected" in e.text]
    assert len(td) == 1 and not nav.armed and not nav.core.armed and not nav.flying
    x = log.state[-1]
    assert math.hypot(x[0] - 2.0, x[1]) < 0.2 and x[2] > REST_Z - 0.05       # on its legs at the target
    assert abs(_wrap(_yaw(log)[-1] - math.pi)) < math.radians(5)             # facing south
    assert -at(log, td[0] - 3.0)[2] < 2.1                                     # never climbed to get there
    assert len([s for s in sc.texts() if "clamped to a landing" in s]) == 1
    after = [r for t, r in sc.results if t > td[0] + 0.01]
    assert after and all(r.code == 1 and "not armed" in r.text for r in after)    # the stream, landed


# ------------------------------------------------------------------ offboard_velocity_ned.py
def test_flight_velocity_takeoff_keeps_climbing_reversal_followed_yaw_streamed():
    # from the ground: up 2 m/s for 4 s (spin-up included), W 2 m/s facing east 4 s, E 2 m/s 4 s, stop
    def v(vn, ve, vd, yaw):
        return lambda nav: nav.set_position_target(None, (vn, ve, vd), yaw)
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm())]
    acts += _stream(0.5, 4.5, v(0.0, 0.0, -2.0, 0.0)) + _stream(4.5, 8.5, v(0.0, -2.0, 0.0, math.pi / 2))
    acts += _stream(8.5, 12.5, v(0.0, 2.0, 0.0, math.pi / 2)) + _stream(12.5, 16.0, v(0.0, 0.0, 0.0, math.pi / 2))
    nav, sc, log = fly(acts, 16.0)
    assert all(r.code == 0 for _, r in sc.results)
    vel = np.gradient(log.state[:, :3], log.t, axis=0)
    up = (log.t > 3.5) & (log.t < 4.7)
    assert -vel[up, 2].min() > 1.85 and -at(log, 4.5)[2] > 1.5               # the commanded climb rate, flown
    w = (log.t > 4.5) & (log.t < 8.5)
    e = (log.t > 8.5) & (log.t < 12.5)
    assert vel[w, 1].min() < -1.9 and vel[e, 1].max() > 1.9                  # each leg reaches its velocity
    t_rev = log.t[e][np.argmax(vel[e, 1] > 1.9)] - 8.5
    assert t_rev < 4.0 / P0.guided_accel + 0.6                               # the reversal at GUID_ACCEL
    # net east displacement of W 4 s + E 4 s + stop: what the velocity reference at GUID_ACCEL does (about
    # -V^2/a: the vehicle cannot reverse faster), flown within 0.4 m; WPNAV_ACCEL's 0.5 m/s^2 gave -8 m
    ref = VelocityTrack(4.5, (0.0, 0.0, 0.0), (0.0, 0.0, -2.0), P0.guided_accel, GUIDED_JERK)
    for k in range(int(11.5 / 0.002)):
        tk = 4.5 + (k + 1) * 0.002
        ref.target = [0.0, -2.0 if tk <= 8.5 else (2.0 if tk <= 12.5 else 0.0), 0.0]
        ref.at(tk)
    net = log.state[-1, 1] - at(log, 4.5)[1]
    assert -3.0 < ref.p[1] < -1.5 and net == pytest.approx(ref.p[1], abs=0.4), (net, ref.p[1])
    yaw = _yaw(log)
    assert abs(_wrap(at_yaw := yaw[int(np.searchsorted(log.t, 9.0))]) - math.pi / 2) < math.radians(3), at_yaw
    assert nav.armed and nav.flying
    assert any("taking off for the climbing velocity" in s for s in sc.texts())


# ------------------------------------------------------------------ mission.py: speeds above the limit
def test_mission_and_command_speeds_above_the_limit_are_clamped_and_announced_once():
    nav, core = make()
    top = P0.vel_max_xy
    items = []
    for i, n in enumerate((0.0, 10.0, 20.0)):      # MAVSDK: NAV_WAYPOINT + DO_CHANGE_SPEED per MissionItem
        items.append(item(2 * i, 16, frame=6, n=n, h=25.0))
        items.append(MissionItem(2 * i + 1, 2, 178, param1=1.0, param2=10.0, param3=-1.0))
    items.append(MissionItem(6, 2, 20))                                     # return to launch after the mission
    for it in items:
        assert nav.validate_item(it).code == 0
    assert nav.set_mission(items).code == 0
    said = texts(nav)
    assert said == [f"Mission: DO_CHANGE_SPEED 10 m/s above NAV_VEL_MAX_XY {top:g} m/s: flown at {top:g} m/s "
                    "(items 1, 3, 5)"]
    ex = nav.ex
    ex.start()
    assert ex.next_nav_item(nav._set_speed, nav._reached).seq == 0
    ex.item_done()
    assert ex.next_nav_item(nav._set_speed, nav._reached).seq == 2 and nav.speed == top   # flown at the limit
    # the command (and DO_REPOSITION's speed, which the endpoint passes to it): clamped, announced each time
    r = nav.change_speed(12.0)
    assert r.code == 0 and nav.speed == top and "NAV_VEL_MAX_XY" in r.text
    assert [s for s in texts(nav) if "clamped to" in s] == [f"Speed 12 m/s above NAV_VEL_MAX_XY {top:g} m/s: "
                                                            f"clamped to {top:g} m/s"]
    assert nav.change_speed(0.0).code == 2 and nav.change_speed(-5.0).code == 2 and nav.speed == top
    assert nav.change_speed(-1.0).code == 0 and nav.speed == top            # -1: unchanged
    bad = items[:1] + [MissionItem(1, 2, 178, param2=0.0)]
    assert nav.set_mission(bad).code == M.INVALID_PARAM2


# ------------------------------------------------------------------ mission_raw.py: 30 m within the fence
def test_a_30_m_plan_is_within_fence_alt_max_higher_stays_refused():
    assert P0.fence_alt_max == 30.0 == P0.alt_max
    assert "Ingenuity flew up to 24 m" in describe()["fence_alt_max"]["source"]
    nav, core = make()
    raw = [item(0, 16, frame=3, n=295.0, h=30.0, current=1), item(1, 16, frame=3, n=300.0, e=5.0, h=30.0)]
    assert nav.set_mission(raw).code == 0 and nav.ex.first_seq() == 0        # PX4-style: seq 0 is flown
    r = nav.set_mission([raw[0], item(1, 16, frame=3, n=300.0, h=31.0)])
    assert r.code == M.INVALID_PARAM7 and "FENCE_ALT_MAX 30 m" in r.text
    r = nav.set_mission([item(0, 16, frame=3, n=600.0, h=10.0)])
    assert r.code == M.INVALID_PARAM5_X and "FENCE_RADIUS" in r.text


# ------------------------------------------------------------------ geofence.py
def _poly(d=0.0001):
    lat, lon = HOME.lat_deg, HOME.lon_deg
    pts = [(lat - d, lon - d), (lat + d, lon - d), (lat + d, lon + d), (lat - d, lon + d)]
    return [MissionItem(i, 0, M.FENCE_POLY_IN, param1=4.0, x=int(round(a * 1e7)), y=int(round(b * 1e7)),
                        mission_type=1) for i, (a, b) in enumerate(pts)]


def test_fence_with_mavsdk_no_circle_and_mavproxy_return_point_is_stored_and_enforced_as_sent():
    nav, core = make()
    items = _poly() + [MissionItem(4, 0, M.FENCE_CIRCLE_IN, param1=0.0, x=0, y=0, mission_type=1)]
    assert nav.set_mission(items, 1).code == 0
    assert nav.mission(1) == items                                           # downloaded back as sent
    assert [z[0] for z in nav.ex.fence.zones] == ["polygon"]                 # the radius-0 circle: none
    assert nav.ex.fence.breach(0.0, 0.0) == "" and "polygon" in nav.ex.fence.breach(10.0, 0.0)
    # MAVProxy's `fence load` of a legacy point file: return point first, then the polygon
    ret = MissionItem(0, 0, M.FENCE_RETURN_POINT, x=int(round(HOME.lat_deg * 1e7)),
                      y=int(round(HOME.lon_deg * 1e7)), mission_type=1)
    legacy = [ret] + [MissionItem(i + 1, 0, M.FENCE_POLY_IN, param1=4.0, x=p.x, y=p.y, mission_type=1)
                      for i, p in enumerate(_poly())]
    assert nav.set_mission(legacy, 1).code == 0 and nav.mission(1) == legacy
    assert [z[0] for z in nav.ex.fence.zones] == ["polygon"]


def test_a_fence_uploaded_in_flight_with_the_vehicle_outside_triggers_the_fence_failsafe():
    nav, core, t = airborne()
    far = [MissionItem(i, 3, M.FENCE_POLY_IN, param1=4.0, x=p.x, y=p.y, mission_type=1)
           for i, p in enumerate(item(0, 16, n=n, e=e) for n, e in ((40, 40), (60, 40), (60, 60), (40, 60)))]
    far.append(MissionItem(4, 0, M.FENCE_CIRCLE_IN, param1=0.0, mission_type=1))
    assert nav.set_mission(far, 1).code == 0
    run(nav, t, t + 0.1, state(p=(0.0, 0.0, -3.0)))
    assert any("geofence breach: outside inclusion polygon" in s for s in texts(nav))
    assert nav.mode == Mode.RTL                                              # FENCE_ACTION 2


def test_loiter_is_accepted_on_the_ground_disarmed():
    nav, core = make()
    assert nav.set_mode(Mode.GUIDED).code == 0 and not nav.armed
    assert nav.set_mode(Mode.LOITER).code == 0 and nav.mode == Mode.LOITER   # MAVSDK Offboard.stop() -> Hold
    nav.set_mode(Mode.GUIDED)
    nav.arm()
    assert nav.disarm().code == 0
    assert nav.set_mode(Mode.LOITER).code == 0
