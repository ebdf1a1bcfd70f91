"""GCS endpoint telemetry: heartbeat, every stream at its default rate in SIMULATION time, rates changed with
SET_MESSAGE_INTERVAL and the SR_*_HZ parameters, REQUEST_MESSAGE, AUTOPILOT_VERSION, navigator events."""

from __future__ import annotations

import math
import time
from collections import Counter

import pytest
from test_gcs_endpoint_harness import STEP_US, M, Rig

from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.vehicle_api import Event, Mode

STEPS_PER_S = 1_000_000 // STEP_US
DEFAULT_HZ = {"HEARTBEAT": 1, "ATTITUDE": 10, "ATTITUDE_QUATERNION": 10, "LOCAL_POSITION_NED": 10,
              "GLOBAL_POSITION_INT": 10, "VFR_HUD": 4, "NAV_CONTROLLER_OUTPUT": 4, "SYS_STATUS": 2,
              "EXTENDED_SYS_STATE": 2, "EKF_STATUS_REPORT": 2, "BATTERY_STATUS": 1, "MISSION_CURRENT": 1}


@pytest.fixture
def rig():
    with Rig() as r:
        yield r


def rates(rig: Rig, seconds: float = 2.0) -> Counter:
    msgs = rig.collect(int(seconds * STEPS_PER_S))
    return Counter(m.get_type() for m in msgs)


def test_heartbeat_identity_mode_and_armed_bit(rig):
    hb = rig.wait("HEARTBEAT")
    assert hb.type == M.MAV_TYPE_COAXIAL == 3
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA == 3      # the ArduCopter personality
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & 128
    assert hb.custom_mode == Mode.LOITER == 5
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    rig.nav.armed, rig.nav.mode = True, Mode.AUTO
    hb = rig.wait("HEARTBEAT")
    assert hb.base_mode & 128 and hb.custom_mode == 3 and hb.system_status == M.MAV_STATE_ACTIVE


def test_heartbeat_is_mavlink2(rig):
    hb = rig.wait("HEARTBEAT")
    assert hb.get_msgbuf()[0] == 0xFD        # MAVLink 2 start-of-frame


def test_every_stream_at_its_default_rate_of_simulation_time(rig):
    c = rates(rig, 4.0)
    for name, hz in DEFAULT_HZ.items():
        assert abs(c[name] - 4 * hz) <= 1, (name, c[name])
    assert 0 <= c["HOME_POSITION"] <= 2                         # 0.2 Hz
    assert c["AUTOPILOT_VERSION"] == 0                          # on request only


def test_rates_follow_simulation_time_not_wall_time(rig):
    w0 = rig.clock.t
    c = rates(rig, 2.0)
    assert rig.clock.t == w0              # the endpoint's wall clock (fake) did not move at all ...
    assert abs(c["ATTITUDE"] - 20) <= 1   # ... yet 2 s of simulation brought 20 ATTITUDE (10 Hz)


def test_stream_contents_follow_the_status(rig):
    msgs = {m.get_type(): m for m in rig.collect(STEPS_PER_S)}
    att = msgs["ATTITUDE"]
    assert att.yaw == pytest.approx(0.5, abs=1e-6) and att.roll == pytest.approx(0.0, abs=1e-6)
    assert att.yawspeed == pytest.approx(0.03)
    q = msgs["ATTITUDE_QUATERNION"]
    assert (q.q1, q.q4) == pytest.approx((math.cos(0.25), math.sin(0.25)))
    lp = msgs["LOCAL_POSITION_NED"]
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx((1.0, 2.0, -3.0, 0.5, -0.25, -0.1))
    assert lp.time_boot_ms == pytest.approx(rig.t / 1000, abs=1000)
    g = msgs["GLOBAL_POSITION_INT"]
    home = Home(*JEZERO_HOME)
    lat, lon, alt = home.to_geodetic(1.0, 2.0, -3.0)
    assert g.lat == round(lat * 1e7) and g.lon == round(lon * 1e7)
    assert g.alt == round(alt * 1000) and g.relative_alt == 3000
    assert (g.vx, g.vy, g.vz) == (50, -25, -10)
    assert g.hdg == round(math.degrees(0.5) * 100)
    s = msgs["SYS_STATUS"]
    assert s.voltage_battery == 24600 and s.current_battery == 1420 and s.battery_remaining == 87
    assert s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert s.onboard_control_sensors_present & 0x20
    assert msgs["EXTENDED_SYS_STATE"].landed_state == 1
    hud = msgs["VFR_HUD"]
    assert hud.groundspeed == pytest.approx(math.hypot(0.5, 0.25), rel=1e-5) and hud.climb == pytest.approx(0.1)
    assert hud.alt == pytest.approx(JEZERO_HOME[2] + 3.0)
    nco = msgs["NAV_CONTROLLER_OUTPUT"]
    assert nco.wp_dist == 12 and nco.target_bearing == 90
    assert msgs["EKF_STATUS_REPORT"].flags == 0x1FF | M.ESTIMATOR_PRED_POS_HORIZ_ABS   # origin set: absolute too
    assert msgs["EKF_STATUS_REPORT"].pos_horiz_variance == pytest.approx(0.2)
    b = msgs["BATTERY_STATUS"]
    assert b.voltages[0] == 24600 and b.battery_remaining == 87 and b.energy_consumed == 126
    mc = msgs["MISSION_CURRENT"]
    assert mc.seq == 0 and mc.total == 0


def test_prearm_bit_clear_when_prearm_fails():
    with Rig() as rig:
        rig.nav.prearm_ok = False
        s = rig.wait("SYS_STATUS")
        assert s.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
        assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_set_message_interval_changes_one_stream_in_simulation_time(rig):
    acks = rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 20_000)   # 50 Hz
    assert [a.result for a in acks] == [0]
    c = rates(rig, 2.0)
    assert abs(c["ATTITUDE"] - 100) <= 2
    assert abs(c["ATTITUDE_QUATERNION"] - 20) <= 1          # the rest of its group unchanged
    assert [a.result for a in rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)] == [0]
    assert rates(rig, 1.0)["ATTITUDE"] == 0                  # -1 disables
    assert [a.result for a in rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0)] == [0]
    assert abs(rates(rig, 2.0)["ATTITUDE"] - 20) <= 1        # 0 restores the default
    # a stream off by default can be switched on; HEARTBEAT too can be changed
    rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HOME_POSITION, 100_000)
    rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HEARTBEAT, 250_000)
    c = rates(rig, 2.0)
    assert abs(c["HOME_POSITION"] - 20) <= 1 and abs(c["HEARTBEAT"] - 8) <= 1


def test_set_message_interval_refuses_what_is_not_streamed(rig):
    assert [a.result for a in rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)] == [3]
    assert [a.result for a in rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                          1000)] == [3]
    assert [a.result for a in rig.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE,
                                          math.nan)] == [2]


def test_get_message_interval_reports_it(rig):
    rig.mav.command_long_send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_VFR_HUD, 0, 0, 0, 0, 0, 0)
    mi = rig.wait("MESSAGE_INTERVAL")
    assert mi.message_id == M.MAVLINK_MSG_ID_VFR_HUD and mi.interval_us == 250_000


def test_stream_rate_parameters_set_the_group_defaults(rig):
    rig.mav.param_set_send(1, 1, b"SR_NAV_HZ", 20.0, M.MAV_PARAM_TYPE_REAL32)
    pv = rig.wait("PARAM_VALUE", lambda m: m.param_id == "SR_NAV_HZ")
    assert pv.param_value == 20.0
    c = rates(rig, 1.0)
    assert abs(c["VFR_HUD"] - 20) <= 1 and abs(c["NAV_CONTROLLER_OUTPUT"] - 20) <= 1


@pytest.mark.parametrize("name", sorted(set(DEFAULT_HZ) | {"HOME_POSITION", "AUTOPILOT_VERSION"}))
def test_request_message_sends_it_once_and_acks(rig, name):
    rig.step(STEPS_PER_S + 5)        # past the first burst of every stream
    msg_id = getattr(M, "MAVLINK_MSG_ID_" + name)
    rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
    got = rig.step(2)
    assert [m.result for m in got if m.get_type() == "COMMAND_ACK"] == [0]
    assert name in [m.get_type() for m in got]


def test_request_message_unknown_is_unsupported(rig):
    assert [a.result for a in rig.command(M.MAV_CMD_REQUEST_MESSAGE, 12345)] == [3]


def test_autopilot_version_capabilities(rig):
    rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              0, 0, 0, 0, 0, 0)
    av = rig.wait("AUTOPILOT_VERSION")
    caps = av.capabilities
    for bit in ("MISSION_INT", "COMMAND_INT", "MAVLINK2", "PARAM_FLOAT", "MISSION_FLOAT",
                "SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "MISSION_FENCE"):
        assert caps & getattr(M, "MAV_PROTOCOL_CAPABILITY_" + bit), bit
    # the fake navigator stores fences but refuses rally points; no FTP, no terrain
    for bit in ("MISSION_RALLY", "FTP", "TERRAIN", "SET_ATTITUDE_TARGET"):
        assert not caps & getattr(M, "MAV_PROTOCOL_CAPABILITY_" + bit), bit
    rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0)
    assert rig.wait("AUTOPILOT_VERSION").capabilities == caps


def test_get_home_position(rig):
    acks = rig.command(M.MAV_CMD_GET_HOME_POSITION)
    assert [a.result for a in acks] == [0]
    hp = [m for m in rig.received if m.get_type() == "HOME_POSITION"][-1]
    assert hp.latitude == round(JEZERO_HOME[0] * 1e7) and hp.longitude == round(JEZERO_HOME[1] * 1e7)
    assert hp.altitude == round(JEZERO_HOME[2] * 1000)


def test_navigator_events_are_published(rig):
    rig.nav.events += [Event("statustext", severity=4, text="Battery low: 25 % left, returning"),
                       Event("item_reached", seq=3), Event("mission_current", seq=2),
                       Event("statustext", severity=6, text="x" * 120)]
    rig.nav.current = 2
    got = rig.step(10)
    texts = [m for m in got if m.get_type() == "STATUSTEXT"]
    assert texts[0].text == "Battery low: 25 % left, returning" and texts[0].severity == 4
    long = texts[1:]
    assert "".join(t.text for t in long) == "x" * 120 and len(long) == 3
    assert {t.id for t in long} == {long[0].id} and [t.chunk_seq for t in long] == [0, 1, 2]
    assert [m.seq for m in got if m.get_type() == "MISSION_ITEM_REACHED"] == [3]
    assert 2 in [m.seq for m in got if m.get_type() == "MISSION_CURRENT"]


def test_service_does_nothing_when_nothing_is_due(rig):
    """The idle path (every stream parked, no events due, nothing received) sends nothing and asks the
    navigator nothing: it is a failed ``recvfrom`` and a few comparisons.  (Its cost is printed, not asserted:
    a timed assertion only measures the machine's load.)"""
    rig.step(STEPS_PER_S)
    ep = rig.ep
    ep.schedule.due = {k: 1 << 60 for k in ep.schedule.due}
    ep.schedule._refresh()
    ep._next_events = 1 << 60
    calls = rig.nav.status_calls
    t0 = time.perf_counter()
    got = rig.step(2000)
    per = (time.perf_counter() - t0) / 2000
    print(f"idle service + client poll: {per * 1e6:.2f} us")
    assert got == []
    assert rig.nav.status_calls == calls


def test_heartbeat_at_least_once_a_wall_second_when_the_simulation_is_slow():
    """HEARTBEAT is due every simulated second, and also whenever a wall second has passed without one: a
    simulation running at 0.1x real time (an overloaded machine) still shows a live vehicle at 1 Hz."""
    with Rig() as rig:
        rig.step(10)
        beats = []
        for _ in range(500):                   # 1 s of simulation at 0.1x real time: 10 s of wall time
            rig.clock.t += 0.02
            beats += [rig.clock.t for m in rig.step() if m.get_type() == "HEARTBEAT"]
        assert 9 <= len(beats) <= 12, beats
        assert max(b - a for a, b in zip(beats, beats[1:], strict=False)) <= 1.0 + 0.02 + 1e-9
        # at real time or faster, only the simulation-time schedule: 1 per simulated second
        n = sum(m.get_type() == "HEARTBEAT" for m in rig.step(1500))       # 3 s of simulation, clock still
        assert n == 3
