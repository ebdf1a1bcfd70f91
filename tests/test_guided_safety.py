"""GUIDED flight is safe (issue 12 item 4): every target checked against the ground, the vehicle's limits,
the fence and NaN/inf; velocities clamped (announced once); touchdown detected in every task, so the vehicle
never stays armed on the ground with the rotors producing thrust; a stopped velocity stream holds after
GUID_TIMEOUT.  Navigator-level checks with the stand-in core of ``test_navigation`` (the estimate is scripted,
the thrust demand set through the core's last command), then the in-process flight (plant + flight core)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from test_navigation import REST_Z, make, run, state, texts
from test_navigation_flight import at, fly

from autopilot.navigation import NavParams
from autopilot.vehicle_api import Mode

P0 = NavParams()
LOWEST = -REST_Z + P0.min_clearance           # lowest target height above home (m)


def _thrust(core, nav, frac):
    """Make the stand-in core's last command demand ``frac`` of hover thrust."""
    u0, k = nav._thrust_k
    core.record.command = SimpleNamespace(u=np.array([u0 + (frac - 1.0) / k, 0.0, 0.0, 0.0]),
                                          saturated=np.zeros(4, dtype=bool))     # as Command: none saturated


def airborne(params=None, h=3.0):
    """A stand-in vehicle in GUIDED, taken off to ``h`` (the scripted estimate climbs to it), hovering."""
    nav, core = make(params)
    nav.set_mode(Mode.GUIDED)
    assert nav.arm().code == 0 and nav.takeoff(h).code == 0
    _thrust(core, nav, 1.0)
    t = P0.takeoff_spinup + 0.1
    run(nav, 0.0, t)
    t1 = t + 8.0
    run(nav, t, t1, state(p=(0.0, 0.0, -h)))
    assert nav.flying and nav.tasks[0].kind == "hold"
    nav.drain_events()
    return nav, core, t1


# ------------------------------------------------------------------ each bad target: refused or clamped
def test_bad_position_and_reposition_targets_are_refused_with_the_limit_named():
    nav, core, t = airborne()
    cases = {
        (0.0, 0.0, 1.0): "at or below the ground",          # the z = +1 m
        (0.0, 0.0, -0.3): "at or below the ground",         # above home, but below NAV_MIN_CLEAR
        (0.0, 0.0, -32.0): "FENCE_ALT_MAX",
        (600.0, 0.0, -3.0): "FENCE_RADIUS",
        (math.inf, 0.0, -3.0): "infinite",
        (1.0, -math.inf, -3.0): "infinite",
    }
    for ned, why in cases.items():
        r = nav.reposition(ned, None)
        assert r.code == 2 and why in r.text and r.text.startswith("Reposition:"), (ned, r)
        if why == "at or below the ground":
            continue             # a position target there is a landing (test_guided_examples), not a refusal
        r = nav.set_position_target(ned, None, None)
        assert r.code == 2 and why in r.text, (ned, r)
        r = nav.set_position_target(ned, (0.5, 0.0, 0.0), None)        # position + velocity: the same checks
        assert r.code == 2 and why in r.text, (ned, r)
    assert nav.set_position_target((1.0, 0.0, -3.0), None, math.inf).code == 2
    nav.set_params(nav.params.replace(fence_enable=0.0))        # the vehicle's own ceiling, fence or not
    for r in (nav.set_position_target((0.0, 0.0, -35.0), None, None), nav.reposition((0.0, 0.0, -35.0), None)):
        assert r.code == 2 and "NAV_ALT_MAX 30 m" in r.text, r
    assert nav.set_position_target(None, (math.nan, 0.0, 0.0), None).code == 2      # neither
    assert nav.tasks[0].kind == "hold"                                             # nothing replaced the hold
    # the vehicle keeps hovering where it was
    out = run(nav, t, t + 1.0, state(p=(0.0, 0.0, -3.0)))
    assert out.setpoint is not None and np.allclose(out.setpoint.position, (0.0, 0.0, -3.0), atol=1e-6)
    assert nav.armed and core.armed
    # a ground target while flying: clamped to a landing there (announced), not refused
    r = nav.set_position_target((0.0, 0.0, 1.0), None, None)
    assert r.code == 0 and [k.kind for k in nav.tasks] == ["goto", "land"]
    assert any("clamped to a landing" in s for s in texts(nav))


def test_takeoff_height_and_speed_change_are_held_to_the_limits():
    nav, core = make(NavParams(fence_enable=0.0))
    nav.set_mode(Mode.GUIDED)
    nav.arm()
    for h, why in [(0.3, "lowest takeoff height"), (-1.0, "lowest takeoff height"), (35.0, "NAV_ALT_MAX"),
                   (math.inf, "not a number")]:
        r = nav.takeoff(h)
        assert r.code == 2 and why in r.text, (h, r)
    assert not nav.tasks
    r = nav.change_speed(6.0)                                   # above the limit: flown at the limit
    assert r.code == 0 and "NAV_VEL_MAX_XY" in r.text and nav.speed == P0.vel_max_xy
    assert nav.takeoff(math.nan).code == 0 and nav.tasks[0].target[2] == pytest.approx(-P0.takeoff_alt)


def test_nan_components_mean_not_given_velocity_targets_are_clamped_once():
    nav, core, t = airborne()
    # a velocity with NaN position (type_mask position ignored arrives as None; NaN is the same)
    assert nav.set_position_target((math.nan,) * 3, (0.5, 0.0, 0.0), None).code == 0
    assert nav.tasks[0].kind == "velocity"
    # a position with NaN velocity: a seek; a NaN component keeps the reference's (here its height)
    assert nav.set_position_target((2.0, 1.0, math.nan), (math.nan,) * 3, math.nan).code == 0
    assert nav.tasks[0].kind == "seek" and nav.tasks[0].target == pytest.approx((2.0, 1.0, -3.0))
    nav.drain_events()
    for _ in range(10):                                         # a 20 Hz stream beyond the limits
        assert nav.set_position_target(None, (8.0, 6.0, -4.0), None).code == 0
        run(nav, t, t + 0.05, state(p=(0.0, 0.0, -3.0)))
        t += 0.05
    vel = nav.tasks[0].target
    assert math.hypot(vel[0], vel[1]) == pytest.approx(P0.vel_max_xy) and vel[0] / vel[1] == pytest.approx(8 / 6)
    assert vel[2] == pytest.approx(-P0.vel_max_up)
    said = [s for s in texts(nav) if "clamped" in s]
    assert said == ["GUIDED: velocity clamped: horizontal 10.0 m/s to NAV_VEL_MAX_XY 5 m/s, "
                    "climb 4.0 m/s to NAV_VEL_MAX_UP 2 m/s"]                  # once for the stream
    assert nav.set_position_target(None, (0.0, 0.0, 3.0), None).code == 0
    assert nav.tasks[0].target[2] == pytest.approx(P0.vel_max_dn)
    assert [s for s in texts(nav) if "clamped" in s] == ["GUIDED: velocity clamped: descent 3.0 m/s to "
                                                         "NAV_VEL_MAX_DN 1 m/s"]


def test_a_far_track_target_is_sought_not_stepped():
    nav, core, t = airborne()
    assert nav.set_position_target((20.0, 0.0, -3.0), (1.0, 0.0, 0.0), None).code == 0
    prev = np.array(nav.ref_p)
    for _ in range(200):
        t += 0.002
        out = nav.update(t, state(p=(0.0, 0.0, -3.0)), False)
        step = np.linalg.norm(out.setpoint.position - prev)
        assert step < P0.wp_speed * 0.002 + 1e-9                           # the reference moves at <= cruise
        prev = out.setpoint.position


# ------------------------------------------------------------------ touchdown in every task
@pytest.mark.parametrize("kind, command", [
    ("goto", lambda nav: nav.reposition((2.0, 0.0, -3.0), None)),
    ("seek", lambda nav: nav.set_position_target((2.0, 0.0, -3.0), None, None)),
    ("velocity", lambda nav: nav.set_position_target(None, (0.0, 0.0, 0.5), None)),
    ("track", lambda nav: nav.set_position_target((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), None)),
    ("hold", lambda nav: nav.set_mode(Mode.BRAKE)),
])
def test_touchdown_disarms_in_every_task(kind, command):
    """The estimate sits on the ground, not descending, with a thrust demand below LAND_DET_THR: whatever the
    task, it disarms after LAND_DET_TIME (announced); with hover thrust it stays armed (held just above)."""
    nav, core, t = airborne()
    command(nav)
    run(nav, t, t + 0.01, state(p=(0.0, 0.0, -3.0)))
    assert nav.tasks[0].kind == kind
    mode = nav.mode.name
    run(nav, t + 0.01, t + 0.4, state(p=(0.0, 0.0, REST_Z)))     # hover thrust on the ground: not landed
    assert nav.armed
    _thrust(core, nav, 0.3)
    run(nav, t + 0.4, t + 0.4 + P0.land_detect_time - 0.05, state(p=(0.0, 0.0, REST_Z)))
    assert nav.armed                                            # not before LAND_DET_TIME
    run(nav, t + 0.35 + P0.land_detect_time, t + 0.6 + P0.land_detect_time, state(p=(0.0, 0.0, REST_Z)))
    assert not nav.armed and not core.armed and not nav.flying
    assert f"Landed: touchdown detected in {mode} ({kind}), disarming" in texts(nav)


def test_low_thrust_in_the_air_is_not_a_touchdown():
    nav, core, t = airborne()
    nav.set_position_target(None, (0.0, 0.0, 0.5), None)
    _thrust(core, nav, 0.3)
    run(nav, t, t + 3.0, state(p=(0.0, 0.0, -1.5)))            # 1.3 m up, not moving: not on the ground
    assert nav.armed


# ------------------------------------------------------------------ on the ground in GUIDED
def test_on_the_ground_a_target_takes_off_a_ground_target_stays():
    nav, core = make()
    nav.set_mode(Mode.GUIDED)
    nav.arm()
    assert nav.set_position_target((0.0, 0.0, 0.0), None, None).code == 0       # at home, on the ground
    assert nav.set_position_target(None, (0.0, 0.0, 0.0), None).code == 0
    assert not nav.tasks
    assert nav.set_position_target((0.0, 0.0, 1.0), None, None).code == 0       # below the ground: stays
    assert not nav.tasks
    r = nav.set_position_target(None, (1.0, 0.0, 0.0), None)
    assert r.code == 2 and "climb" in r.text
    assert nav.set_position_target((1.0, 0.0, -4.0), None, None).code == 0
    assert [k.kind for k in nav.tasks] == ["takeoff", "seek"] and nav.tasks[0].target[2] == -4.0
    assert nav.set_position_target((1.0, 2.0, -4.0), None, None).code == 0      # streamed: the seek follows
    assert [k.kind for k in nav.tasks] == ["takeoff", "seek"] and nav.tasks[1].target == (1.0, 2.0, -4.0)
    nav2, _ = make()
    nav2.set_mode(Mode.GUIDED)
    nav2.arm()
    assert nav2.set_position_target(None, (0.0, 0.0, -1.0), None).code == 0     # a climb: takes off
    assert [k.kind for k in nav2.tasks] == ["takeoff", "velocity"]
    assert -nav2.tasks[0].target[2] == pytest.approx(-REST_Z + 1.0)
    nav3, _ = make()
    nav3.set_mode(Mode.GUIDED)
    assert nav3.set_position_target((0.0, 0.0, -3.0), None, None).code == 1      # disarmed


# ------------------------------------------------------------------ the in-process flight
GUIDED_2M = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
             (0.4, lambda nav: nav.takeoff(2.0))]


def _stream(t0, t1, fn, rate=20.0):
    return [(t0 + k / rate, fn) for k in range(int(round((t1 - t0) * rate)))]


def test_flight_below_ground_target_stream_is_a_landing_there_no_slide():
    # the case: a 20 Hz stream of z = +1 m while hovering at 2 m -> clamped to a landing where it is
    # (announced once, the stream keeps the same landing): LAND_SPEED at touchdown, disarm, no slide
    below = _stream(7.0, 12.0, lambda nav: nav.set_position_target((0.0, 0.0, 1.0), None, None))
    nav, sc, log = fly(GUIDED_2M + below, 13.0)
    assert all(r.code in (0, 1) for t, r in sc.results if t >= 7.0)            # accepted; after disarm: landed
    assert len([s for s in sc.texts() if "clamped to a landing" in s]) == 1
    td = [t for t, e in sc.events if e.kind == "statustext" and "touchdown detected" in e.text]
    assert len(td) == 1 and td[0] < 7.0 + 1.0 / P0.land_speed_high + 1.8 / P0.land_speed + 1.0, td
    assert not nav.armed and not nav.core.armed and not nav.flying
    _no_slide_touchdown(log, 7.0)


def _no_slide_touchdown(log, t0):
    contact = log.t[np.argmax((log.t > t0) & (log.state[:, 2] > REST_Z - 0.02))]
    i = log.t > contact
    assert np.ptp(log.state[i, 0]) < 0.05 and np.ptp(log.state[i, 1]) < 0.05      # no slide along the ground
    vz = np.gradient(log.state[:, 2], log.t)
    j = (log.t > t0) & (log.state[:, 2] > -0.7) & (log.state[:, 2] < -0.4)
    assert np.median(vz[j]) == pytest.approx(P0.land_speed, abs=0.06)             # the touchdown speed
    assert log.state[-1, 2] > -0.25                                               # on its legs


def test_flight_a_descending_velocity_touches_down_and_disarms_without_sliding():
    # a descending velocity stream with a horizontal part -> slowed to LAND_SPEED near the ground, the
    # horizontal speed brought to zero, touchdown, disarm, no slide
    down = _stream(7.0, 13.0, lambda nav: nav.set_position_target(None, (0.5, 0.0, 0.8), None))
    nav, sc, log = fly(GUIDED_2M + down, 13.0)
    td = [t for t, e in sc.events if e.kind == "statustext" and "touchdown detected in GUIDED (velocity)" in e.text]
    assert td and td[0] < 7.0 + 2.0 / 0.8 + 2.0, td                 # ~1.2 m at 0.8, the last metre at 0.5
    assert not nav.armed and not nav.core.armed and not nav.flying
    assert any("as a landing" in s for s in sc.texts())
    _no_slide_touchdown(log, 7.0)


def test_flight_a_stopped_velocity_stream_holds_after_guid_timeout():
    # 1.5 m/s north streamed at 20 Hz from 7 s to 9 s, then silence: at 9 + GUID_TIMEOUT it stops and holds
    vel = _stream(7.0, 9.0, lambda nav: nav.set_position_target(None, (1.5, 0.0, 0.0), None))
    nav, sc, log = fly(GUIDED_2M + vel, 20.0)
    held = [t for t, e in sc.events if e.kind == "statustext" and "GUID_TIMEOUT" in e.text]
    assert len(held) == 1 and held[0] == pytest.approx(8.95 + P0.guided_timeout, abs=0.01)
    vn = np.gradient(log.state[:, 0], log.t)
    stop = 1.5 * 1.875 / P0.brake_accel                                  # the stop profile's duration
    after = log.t > held[0] + stop + 3.0                                   # the position loop settled
    assert np.abs(vn[after]).max() < 0.03                                 # at rest
    # holding where it stopped (the start at GUID_ACCEL leaves the position loop ~8 cm behind, closing slowly)
    assert np.abs(log.state[after, 0] - nav.ref_p[0]).max() < 0.1
    travelled = log.state[-1, 0] - at(log, 7.0)[0]
    assert travelled < 1.5 * (held[0] - 7.0) + 0.5 * 1.5 * stop + 0.3   # no coasting beyond the stop
    assert nav.armed and nav.mode == Mode.GUIDED


def test_flight_guided_position_stream_from_the_ground_takes_off_and_arrives():
    # MAVSDK offboard from the ground: arm in GUIDED, stream a position 3 m up and 2 m north at 20 Hz
    acts = [(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm())]
    acts += _stream(0.5, 14.0, lambda nav: nav.set_position_target((2.0, 0.0, -3.0), None, 0.0))
    nav, sc, log = fly(acts, 14.0)
    assert all(r.code == 0 for _, r in sc.results)
    x = log.state[-1]
    assert np.linalg.norm(x[:3] - (2.0, 0.0, -3.0)) < 0.1 and nav.armed and nav.flying
    assert "GUIDED: taking off to 3.0 m for the target" in sc.texts()


def test_flight_a_velocity_beyond_the_limit_flies_at_the_limit():
    fast = _stream(6.0, 22.0, lambda nav: nav.set_position_target(None, (8.0, 0.0, 0.0), None))
    nav, sc, log = fly(GUIDED_2M + fast, 22.0)
    vn = np.gradient(log.state[:, 0], log.t)
    i = log.t > 6.0 + P0.vel_max_xy / P0.wp_accel + 2.0
    assert np.abs(vn[i] - P0.vel_max_xy).max() < 0.2
    assert [s for s in sc.texts() if "clamped" in s] == [
        "GUIDED: velocity clamped: horizontal 8.0 m/s to NAV_VEL_MAX_XY 5 m/s"]


def test_flight_a_takeoff_lower_than_the_boost_height_completes():
    # 0.5 m: below the end of the boost (TKOFF_BOOST_H above the resting height); the takeoff still ends
    nav, sc, log = fly([(0.2, lambda nav: nav.set_mode(Mode.GUIDED)), (0.3, lambda nav: nav.arm()),
                        (0.4, lambda nav: nav.takeoff(0.5))], 8.0)
    assert sc.results[-1][1].code == 0
    assert abs(-log.state[-1, 2] - 0.5) < 0.05 and nav.armed and nav.flying
    assert nav.tasks[0].kind == "hold" and nav.status().landed_state.name == "IN_AIR"


def test_the_limits_are_served_on_the_parameter_table(tmp_path):
    from test_gcs_autopilot_wiring import _vehicle
    store, core, gcs, nav = _vehicle(tmp_path, feedback="truth")
    try:
        for name, units, value in [("NAV_VEL_MAX_XY", "m/s", 5.0), ("NAV_VEL_MAX_UP", "m/s", 2.0),
                                   ("NAV_VEL_MAX_DN", "m/s", 1.0), ("NAV_ALT_MAX", "m", 30.0),
                                   ("NAV_MIN_CLEAR", "m", 0.2), ("GUID_TIMEOUT", "s", 3.0)]:
            spec = store.spec(name)
            assert store.get(name) == value and spec.units == units and spec.description, name
        assert store.set("NAV_ALT_MAX", 10.0).ok and nav.params.alt_max == 10.0           # live
        assert not store.set("NAV_ALT_MAX", 41.0).ok                                      # beyond the rangefinder
    finally:
        gcs.close()
