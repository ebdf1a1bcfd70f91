"""The vehicle's MAVLink personality (ArduCopter, docs/design.md): what MAVSDK, MAVProxy and QGroundControl read
for identity, modes, global-position health and the GPS, ArduPilot's stream groups, guided mission items and
body-frame targets.  Driven through the real endpoint with a fake navigator (tests/test_gcs_endpoint_harness)."""

from __future__ import annotations

import dataclasses
import math

import pytest
from test_gcs_endpoint_harness import STEP_US, FakeNav, M, Rig, mavutil  # harness: MAVLINK20 before pymavlink

from autopilot.gcs.commands import decode_do_set_mode
from autopilot.geodesy import JEZERO_HOME
from autopilot.vehicle_api import Mode

STEPS_PER_S = 1_000_000 // STEP_US


class HealthNav(FakeNav):
    """FakeNav whose estimator health can be switched."""

    def __init__(self):
        super().__init__()
        self.ekf_healthy = True
        self.ekf_flags = 0x1FF & ~M.ESTIMATOR_POS_HORIZ_ABS

    def status(self):
        return dataclasses.replace(super().status(), ekf_healthy=self.ekf_healthy, ekf_flags=self.ekf_flags,
                                   sensors_present=0x1 | 0x2, sensors_enabled=0x3, sensors_health=0x3)


@pytest.fixture
def rig():
    with Rig(HealthNav()) as r:
        yield r


def _mavsdk_global_ok(s) -> bool:
    """MAVSDK's TelemetryImpl::process_sys_status: present & enabled & healthy of MAV_SYS_STATUS_SENSOR_GPS."""
    b = M.MAV_SYS_STATUS_SENSOR_GPS
    return bool(s.onboard_control_sensors_present & b and s.onboard_control_sensors_enabled & b
                and s.onboard_control_sensors_health & b)


def test_pymavlink_reads_our_modes_as_arducopter(rig):
    hb = rig.wait("HEARTBEAT")
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_COAXIAL
    table = mavutil.mode_mapping_bynumber(hb.type)       # what MAVProxy shows and `mode NAME` sends
    for mode in Mode:
        assert table[int(mode)] in (mode.name, "POSHOLD" if mode.name == "LOITER" else mode.name), mode
    assert mavutil.mode_string_v10(hb) == "LOITER"


def test_global_position_valid_exactly_when_filter_healthy(rig):
    s = rig.wait("SYS_STATUS")
    assert _mavsdk_global_ok(s)
    rig.nav.ekf_healthy = False
    s = rig.wait("SYS_STATUS", lambda m: not _mavsdk_global_ok(m), steps=STEPS_PER_S)
    assert s.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_GPS     # the source stays present
    ekf = rig.wait("EKF_STATUS_REPORT")
    assert not ekf.flags & M.ESTIMATOR_POS_HORIZ_ABS
    rig.nav.ekf_healthy, rig.nav.ekf_flags = True, 0x1 | 0x4 | 0x20        # healthy, but no horizontal position
    s = rig.wait("SYS_STATUS", steps=STEPS_PER_S)
    s = rig.wait("SYS_STATUS", steps=STEPS_PER_S)
    assert not _mavsdk_global_ok(s)
    rig.nav.ekf_flags = 0x1FF & ~M.ESTIMATOR_POS_HORIZ_ABS
    rig.wait("SYS_STATUS", _mavsdk_global_ok, steps=STEPS_PER_S)
    ekf = rig.wait("EKF_STATUS_REPORT")
    assert ekf.flags & M.ESTIMATOR_POS_HORIZ_ABS and ekf.flags & M.ESTIMATOR_POS_HORIZ_REL


def test_gps_receiver_reported_absent_and_origin_given(rig):
    g = rig.wait("GPS_RAW_INT", steps=2 * STEPS_PER_S)
    assert g.fix_type == M.GPS_FIX_TYPE_NO_GPS and g.satellites_visible == 0
    assert g.eph == 65535 and g.epv == 65535
    rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, 0, 0, 0,
                              0, 0, 0)
    o = rig.wait("GPS_GLOBAL_ORIGIN", steps=50)
    assert (o.latitude, o.longitude) == (round(JEZERO_HOME[0] * 1e7), round(JEZERO_HOME[1] * 1e7))
    assert o.altitude == round(JEZERO_HOME[2] * 1000)


def test_request_data_stream_sets_group_rates(rig):
    rig.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_POSITION, 2, 1)
    rig.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_EXTRA1, 5, 0)      # stop attitude
    rig.collect(10)
    got = [m.get_type() for m in rig.collect(4 * STEPS_PER_S)]
    assert abs(got.count("GLOBAL_POSITION_INT") - 8) <= 1 and abs(got.count("LOCAL_POSITION_NED") - 8) <= 1
    assert got.count("ATTITUDE") == 0
    assert abs(got.count("VFR_HUD") - 16) <= 1            # other groups untouched
    rig.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)        # MAVProxy's streamrate 4
    rig.collect(10)
    got = [m.get_type() for m in rig.collect(2 * STEPS_PER_S)]
    assert abs(got.count("ATTITUDE") - 8) <= 1 and abs(got.count("SYS_STATUS") - 8) <= 1
    assert got.count("HEARTBEAT") in (2, 3)               # the heartbeat is never in a group


def test_guided_mission_item_is_a_goto_in_guided_only(rig):
    lat, lon = JEZERO_HOME[0] + 1e-4, JEZERO_HOME[1]
    # MAVProxy `guided LAT LON ALT`: MISSION_ITEM_INT current 2, frame GLOBAL_RELATIVE_ALT
    rig.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 2, 0,
                                  0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), 4.0)
    ack = rig.wait("MISSION_ACK", steps=50)
    assert ack.type == M.MAV_MISSION_ERROR                  # not in GUIDED, as ArduCopter
    assert not [c for c in rig.nav.calls if c[0] == "reposition"]
    rig.nav.mode = Mode.GUIDED
    rig.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 2, 0,
                                  0, 0, 0, 0, int(lat * 1e7), int(lon * 1e7), 4.0)
    ack = rig.wait("MISSION_ACK", steps=50)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    _, ned, yaw = [c for c in rig.nav.calls if c[0] == "reposition"][-1]
    assert ned[0] == pytest.approx(math.radians(1e-4) * 3396190.0, rel=1e-3) and abs(ned[1]) < 1e-3
    assert ned[2] == pytest.approx(-4.0) and yaw is None
    assert rig.nav.missions[0] == []                         # never stored as a mission
    # MAVProxy `changealt 6`: current 3, altitude only (horizontal position kept)
    rig.mav.mission_item_int_send(1, 1, 0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_CMD_NAV_WAYPOINT, 3, 0,
                                  0, 0, 0, 0, 0, 0, 6.0)
    assert rig.wait("MISSION_ACK", steps=50).type == M.MAV_MISSION_ACCEPTED
    _, ned, _ = [c for c in rig.nav.calls if c[0] == "reposition"][-1]
    assert math.isnan(ned[0]) and math.isnan(ned[1]) and ned[2] == pytest.approx(-6.0)   # horizontal: unchanged


def test_body_frame_targets_rotate_with_heading(rig):
    rig.nav.mode = Mode.GUIDED
    mask = 0b110111111000          # position only
    # MAVProxy `guided forward 2`: BODY_NED x = 2 m; the fake vehicle is at (1, 2, -3) heading 0.5 rad
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_NED, mask, 2.0, 0, 0, 0, 0, 0,
                                               0, 0, 0, 0, 0)
    rig.collect(5)
    _, ned, vel, _ = [c for c in rig.nav.calls if c[0] == "target"][-1]
    assert ned == pytest.approx((1.0 + 2 * math.cos(0.5), 2.0 + 2 * math.sin(0.5), -3.0)) and vel is None
    vmask = 0b110111000111         # velocity only
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_BODY_OFFSET_NED, vmask, 0, 0, 0, 0.0,
                                               1.0, 0.0, 0, 0, 0, 0, 0)
    rig.collect(5)
    _, ned, vel, _ = [c for c in rig.nav.calls if c[0] == "target"][-1]
    assert ned is None and vel == pytest.approx((-math.sin(0.5), math.cos(0.5), 0.0))


@pytest.mark.parametrize("p1, p2, p3, want", [
    (1, 4, math.nan, Mode.GUIDED),            # MAVSDK (ArduPilot) Offboard.start(): FlightMode::Offboard
    (129, 4, math.nan, Mode.GUIDED),          # ... while armed
    (1, 5, math.nan, Mode.LOITER),            # MAVSDK hold(): FlightMode::Hold
    (1, 3, math.nan, Mode.AUTO),              # MAVSDK start_mission(): FlightMode::Mission
    (1, 6, math.nan, Mode.RTL),               # MAVSDK return_to_launch()
    (1, 9, math.nan, Mode.LAND),
    (1, 4, 4, Mode.AUTO),                     # a PX4 main/sub pair (PX4 AUTO.MISSION) is still read as PX4
])
def test_mode_requests_clients_send(p1, p2, p3, want):
    assert decode_do_set_mode(p1, p2, p3).mode == want


def test_every_range_bound_sent_as_float32_is_accepted(tmp_path):
    """PARAM_SET and MAVProxy's `param load` carry float32: a bound rounded to float32 (on either side of the
    exact bound) is the bound, on the vehicle's real table (it was refused for 32 bounds, e.g. LAND_DET_VZ's
    0.01 and ARM_TILT_MAX's 45 deg)."""
    import struct

    from autopilot.params import vehicle_param_store

    def f32(x):
        return struct.unpack("<f", struct.pack("<f", x))[0]

    st = vehicle_param_store()
    tried = 0
    for s in st._specs:
        for b in (s.lo, s.hi):
            if f32(b) == b or abs(b) > 3e38:
                continue
            r = st.set(s.name, f32(b), save=False)
            # refused only by another parameter's constraint (e.g. EKF_IMU_DT <= the prediction step)
            assert (r.ok and r.value == b) or "outside" not in r.reason, (s.name, b, r)
            tried += r.ok
    assert tried >= 20
    f = tmp_path / "p.parm"                   # the same through a parameter file (MAVProxy `param load`)
    f.write_text(f"LAND_DET_VZ,{f32(0.01)!r}\n")
    st.load(str(f))
    assert st.get("LAND_DET_VZ") == 0.01
    assert not st.set("LAND_DET_VZ", 0.0099, save=False).ok          # a value really below is still refused


def test_sysid_thismav_tells_the_truth():
    from test_gcs_endpoint_harness import gcs_store

    store = gcs_store()
    with Rig(store=store, sysid=8) as rig:                  # mars-sitl --instance 7
        assert rig.wait("HEARTBEAT").get_srcSystem() == 8
        rig.mav.param_request_read_send(8, 1, b"SYSID_THISMAV", -1)
        pv = rig.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV", steps=50)
        assert pv.param_value == 8.0
        rig.mav.param_set_send(8, 1, b"SYSID_THISMAV", 3.0, M.MAV_PARAM_TYPE_REAL32)
        pv = rig.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_THISMAV", steps=50)
        assert pv.param_value == 8.0                        # refused: PARAM_VALUE carries the value kept
        assert any("system 8" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
