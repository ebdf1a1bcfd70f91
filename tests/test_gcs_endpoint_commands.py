"""GCS endpoint command protocol: one ACK per command, the clients' real mode payloads, NaN parameters,
addressing, retries, guided setpoints, bad input and GCS link-loss judgement on the wall clock."""

from __future__ import annotations

import math
import struct

import pytest
from test_gcs_endpoint_harness import STEP_US, M, Rig

from autopilot.gcs.commands import decode_do_set_mode, decode_set_mode_message
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.vehicle_api import Mode

NAN = math.nan


@pytest.fixture
def rig():
    with Rig() as r:
        yield r


def results(acks):
    return [a.result for a in acks]


# every command the endpoint knows, with arguments that are accepted by the fake navigator in GUIDED + armed
ALL_COMMANDS = [
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
    (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 5)),
    (M.MAV_CMD_NAV_LAND, ()),
    (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, ()),
    (M.MAV_CMD_DO_SET_MODE, (1, 4)),
    (M.MAV_CMD_MISSION_START, (0, 0)),
    (M.MAV_CMD_DO_SET_MISSION_CURRENT, (0,)),
    (M.MAV_CMD_DO_CHANGE_SPEED, (1, 2.0, -1)),
    (M.MAV_CMD_DO_REPOSITION, (-1, 1, 0, NAN, NAN, NAN, 4.0)),
    (M.MAV_CMD_GET_HOME_POSITION, ()),
    (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_HOME_POSITION,)),
    (M.MAV_CMD_SET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_VFR_HUD, 100_000)),
    (M.MAV_CMD_GET_MESSAGE_INTERVAL, (M.MAVLINK_MSG_ID_VFR_HUD,)),
    (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)),
    (M.MAV_CMD_DO_SET_ROI, ()),                         # not supported -> 3
    (M.MAV_CMD_PREFLIGHT_CALIBRATION, ()),              # not supported -> 3
]


@pytest.mark.parametrize("cmd,params", ALL_COMMANDS, ids=[str(c) for c, _ in ALL_COMMANDS])
def test_every_command_gets_exactly_one_ack(rig, cmd, params):
    rig.nav.armed, rig.nav.mode = True, Mode.GUIDED
    acks = rig.command(cmd, *params)
    assert len(acks) == 1
    expected = 3 if cmd in (M.MAV_CMD_DO_SET_ROI, M.MAV_CMD_PREFLIGHT_CALIBRATION) else None
    if expected is not None:
        assert acks[0].result == expected
    elif cmd in (M.MAV_CMD_MISSION_START, M.MAV_CMD_DO_SET_MISSION_CURRENT):
        assert acks[0].result == 2               # the fake has no mission: refused, still exactly one ACK
    else:
        assert acks[0].result == 0
    assert acks[0].target_system == 255 and acks[0].target_component == 190


def test_command_int_gets_one_ack_too(rig):
    rig.nav.armed = True
    rig.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_TAKEOFF, 0, 0, NAN, NAN, NAN, NAN, 0, 0,
                             JEZERO_HOME[2] + 7.5)
    acks = [m for m in rig.collect(50, "COMMAND_ACK")]
    assert results(acks) == [0]
    assert rig.nav.calls[-1] == ("takeoff", pytest.approx(7.5))
    rig.mav.command_int_send(1, 1, 0, 12345, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert results(rig.collect(50, "COMMAND_ACK")) == [3]


def test_mavproxy_mode_payloads(rig):
    # MAVProxy `mode GUIDED` / `mode AUTO`: DO_SET_MODE p1 = 1, p2 = ArduCopter number, p3 = 0
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4)) == [0] and rig.nav.mode == Mode.GUIDED
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 3)) == [0] and rig.nav.mode == Mode.AUTO
    for number, mode in ((5, Mode.LOITER), (6, Mode.RTL), (9, Mode.LAND), (17, Mode.BRAKE)):
        assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, number)) == [0] and rig.nav.mode == mode
    hb = rig.wait("HEARTBEAT")
    assert hb.custom_mode == 17


def test_mavsdk_mode_payloads(rig):
    # MAVSDK start_mission / return_to_launch / hold: p1 base mode (1, or 129 armed), p2 = 4, p3 = sub mode,
    # the other parameters NaN
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 4, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.mode == Mode.AUTO
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 5, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.mode == Mode.RTL
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 3, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.mode == Mode.LOITER
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 6, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.mode == Mode.LAND
    rig.nav.armed = True
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 129, 4, 2, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.calls[-1] == ("takeoff", 2.0)        # PX4 AUTO.TAKEOFF: default takeoff height


def test_mode_rule_decoding():
    assert decode_do_set_mode(1, 4, 0).mode == Mode.GUIDED       # ArduCopter 4 (MAVProxy)
    assert decode_do_set_mode(1, 4, NAN).mode == Mode.GUIDED
    assert decode_do_set_mode(1, 4, 4).mode == Mode.AUTO         # PX4 AUTO.MISSION (MAVSDK)
    assert decode_do_set_mode(1, 3, 0).mode == Mode.AUTO         # ArduCopter 3
    assert decode_do_set_mode(0, 4, 0).error                     # no CUSTOM_MODE_ENABLED
    assert decode_do_set_mode(1, 42, 0).error                    # unknown number
    assert decode_do_set_mode(1, 6, 1).error                     # PX4 OFFBOARD-with-sub: not supported
    assert decode_set_mode_message(1, 5).mode == Mode.LOITER
    assert decode_set_mode_message(1, (4 << 16) | (5 << 24)).mode == Mode.RTL      # PX4 packed


def test_bad_modes_are_refused_with_a_reason(rig):
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 42)) == [2]
    assert any("unknown mode 42" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 0)) == [2]     # STABILIZE: the navigator refuses
    assert rig.nav.mode == Mode.LOITER


def test_set_mode_message_from_older_pymavlink(rig):
    rig.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    acks = rig.collect(20, "COMMAND_ACK")
    assert rig.nav.mode == Mode.GUIDED
    assert [(a.command, a.result) for a in acks] == [(M.MAVLINK_MSG_ID_SET_MODE, 0)]
    rig.mav.set_mode_send(2, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3)    # another vehicle's
    rig.step(20)
    assert rig.nav.mode == Mode.GUIDED


def test_arm_with_nan_params_and_prearm_refusal_says_why():
    with Rig() as rig:
        rig.nav.prearm_ok = False
        acks = rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, NAN, NAN, NAN, NAN, NAN, NAN)
        assert results(acks) == [4] and not rig.nav.armed
        assert any("PreArm" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
        acks = rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)        # force
        assert results(acks) == [0] and rig.nav.calls[-1] == ("arm", True)
        assert results(rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)) == [0] and not rig.nav.armed
        assert results(rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN)) == [2]


def test_takeoff_nan_params_mavsdk_style(rig):
    rig.nav.armed = True
    assert results(rig.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 2.5)) == [0]
    assert rig.nav.calls[-1] == ("takeoff", 2.5)
    assert results(rig.command(M.MAV_CMD_NAV_TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.calls[-1] == ("takeoff", 2.0)
    assert results(rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, -1)) == [2]


def test_land_rtl_start_set_current_change_speed_reach_the_navigator(rig):
    from autopilot.vehicle_api import MissionItem
    rig.nav.missions[0] = [MissionItem(i, 3, 16) for i in range(4)]
    assert results(rig.command(M.MAV_CMD_MISSION_START, NAN, NAN)) == [0]
    assert rig.nav.calls[-1] == ("start_mission", 0, -1)
    assert results(rig.command(M.MAV_CMD_MISSION_START, 1, 3)) == [0]
    assert rig.nav.calls[-1] == ("start_mission", 1, 3)
    assert results(rig.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, 2)) == [0]
    assert rig.nav.calls[-1] == ("set_current", 2)
    assert results(rig.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 1.5, -1)) == [0]
    assert rig.nav.calls[-1] == ("change_speed", 1.5)
    n = len(rig.nav.calls)
    assert results(rig.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, -1, -1)) == [0]     # -1: no change
    assert len(rig.nav.calls) == n
    assert results(rig.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 50.0)) == [2]      # navigator refuses
    assert results(rig.command(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN)) == [0]
    assert rig.nav.calls[-1] == ("land",)
    assert results(rig.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)) == [0]
    assert rig.nav.calls[-1] == ("rtl",)


def test_reposition_long_and_int(rig):
    rig.nav.mode = Mode.GUIDED
    home = Home(*JEZERO_HOME)
    lat, lon, _ = home.to_geodetic(30.0, -40.0, 0.0)
    assert results(rig.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, 90.0, lat, lon, 6.0)) == [0]
    _, ned, yaw = rig.nav.calls[-1]
    # COMMAND_LONG carries lat/lon as float32: ~2e-6 deg = 0.1 m on Mars (why COMMAND_INT exists)
    assert ned == pytest.approx((30.0, -40.0, -6.0), abs=0.15) and yaw == pytest.approx(math.pi / 2)
    rig.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                             -1, 1, 0, NAN, round(lat * 1e7), round(lon * 1e7), 4.0)
    assert results(rig.collect(20, "COMMAND_ACK")) == [0]
    _, ned, yaw = rig.nav.calls[-1]
    assert ned == pytest.approx((30.0, -40.0, -4.0), abs=0.02) and yaw is None
    # NaN position: the horizontal part unchanged (NaN to the navigator, which keeps what it flies), new height
    assert results(rig.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, NAN, NAN, 8.0)) == [0]
    n, e, d = rig.nav.calls[-1][1]
    assert math.isnan(n) and math.isnan(e) and d == pytest.approx(-8.0)
    rig.nav.mode = Mode.LOITER
    assert results(rig.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, NAN, NAN, 8.0)) == [2]


def test_addressing_target_component_zero_broadcast_and_other_sysid(rig):
    assert results(rig.command(M.MAV_CMD_NAV_LAND, target=1, comp=0)) == [0]
    assert results(rig.command(M.MAV_CMD_NAV_LAND, target=0, comp=0)) == [0]
    n = len(rig.nav.calls)
    assert rig.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, target=2, comp=1) == []       # another vehicle
    assert rig.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, target=1, comp=42) == []      # another component
    assert len(rig.nav.calls) == n and rig.ep.ignored == 2


def test_retry_with_confirmation_is_reacked_not_rerun(rig):
    assert results(rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5)) == [2]   # not armed
    n = len(rig.nav.calls)
    acks = rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5, confirmation=1)
    assert results(acks) == [2] and len(rig.nav.calls) == n
    rig.clock.t += 10.0                                                                # old answer expired
    rig.nav.armed = True
    acks = rig.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 5, confirmation=2)
    assert results(acks) == [0] and len(rig.nav.calls) == n + 1


# ---- bad input -------------------------------------------------------------------------------------------

def _command_bytes(rig: Rig, cmd=M.MAV_CMD_NAV_LAND) -> bytes:
    return rig.mav.command_long_encode(1, 1, cmd, 0, 0, 0, 0, 0, 0, 0, 0).pack(rig.mav)


@pytest.mark.parametrize("garbage", [
    b"\xfd\x09\x00\x00garbage-that-claims-a-frame",
    b"\xff" * 300,
    bytes(range(256)),
    b"\xfe\xf0" + b"\x00" * 10,                    # MAVLink 1 header claiming 240 bytes, truncated
], ids=["fake-v2-header", "ff", "all-bytes", "truncated-v1"])
def test_garbage_datagram_then_valid_command_is_acked(rig, garbage):
    rig.raw(garbage)
    rig.raw(_command_bytes(rig))
    acks = [m for m in rig.collect(10, "COMMAND_ACK") if m.command == M.MAV_CMD_NAV_LAND]
    assert results(acks) == [0]
    assert rig.ep.link.stats.bad_datagrams >= 1


def test_truncated_valid_packet_then_valid_command(rig):
    data = _command_bytes(rig)
    rig.raw(data[: len(data) // 2])
    rig.raw(data)
    assert results([m for m in rig.collect(10, "COMMAND_ACK")]) == [0]
    assert rig.nav.calls.count(("land",)) == 1


def test_unknown_message_id_then_valid_command(rig):
    """A well-formed MAVLink 2 frame with an id this dialect does not know (its CRC cannot be checked)."""
    payload = b"\x01\x02\x03\x04"
    frame = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 7, 255, 190) + (60000).to_bytes(3, "little")
    crc = M.x25crc(frame[1:] + payload)
    crc.accumulate(bytes([77]))                         # the sender's CRC_EXTRA for its message
    rig.raw(frame + payload + struct.pack("<H", crc.crc))
    rig.raw(_command_bytes(rig))
    assert results(rig.collect(10, "COMMAND_ACK")) == [0]
    assert rig.ep.link.stats.unknown + rig.ep.link.stats.bad_datagrams == 1
    assert rig.nav.calls == [("land",)]


def test_garbage_prefix_inside_the_same_datagram(rig):
    rig.raw(b"\xfd\x30\x00\x00junk" + _command_bytes(rig))
    assert results(rig.collect(10, "COMMAND_ACK")) == [0]


def test_bad_crc_is_dropped_and_next_accepted(rig):
    data = bytearray(_command_bytes(rig))
    data[-1] ^= 0xFF
    rig.raw(bytes(data))
    rig.step(5)
    assert rig.nav.calls == []
    rig.raw(_command_bytes(rig))
    assert results(rig.collect(10, "COMMAND_ACK")) == [0]


# ---- guided setpoints ------------------------------------------------------------------------------------

POS_ONLY = 0b0000_1111_1111_1000           # ignore velocity, acceleration, yaw rate; use position + yaw
VEL_ONLY = 0b0000_1101_1100_0111           # ignore position, acceleration, yaw; use velocity


def test_set_position_target_local_ned_in_guided(rig):
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY & ~0x400,
                                               5.0, -2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.7, 0)
    rig.step(3)
    assert not [c for c in rig.nav.calls if c[0] == "target"]
    assert any("not in GUIDED" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
    rig.nav.mode = Mode.GUIDED
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY & ~0x400,
                                               5.0, -2.0, -3.0, 0, 0, 0, 0, 0, 0, 0.7, 0)
    rig.step(3)
    assert rig.nav.calls[-1] == ("target", (5.0, -2.0, -3.0), None, pytest.approx(0.7))
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, VEL_ONLY,
                                               0, 0, 0, 1.0, 0.5, -0.2, 0, 0, 0, 0, 0)
    rig.step(3)
    assert rig.nav.calls[-1] == ("target", None, pytest.approx((1.0, 0.5, -0.2)), None)
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_OFFSET_NED, POS_ONLY,
                                               1.0, 1.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0)
    rig.step(3)
    assert rig.nav.calls[-1] == ("target", (2.0, 3.0, -3.0), None, None)
    n = len(rig.nav.calls)
    rig.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0xFFF, 0, 0, 0, 0, 0, 0, 0, 0,
                                               0, 0, 0)
    rig.mav.set_position_target_local_ned_send(0, 2, 1, M.MAV_FRAME_LOCAL_NED, POS_ONLY, 9, 9, 9, 0, 0, 0,
                                               0, 0, 0, 0, 0)       # another vehicle's
    rig.step(3)
    assert len(rig.nav.calls) == n


def test_set_position_target_global_int_in_guided(rig):
    rig.nav.mode = Mode.GUIDED
    home = Home(*JEZERO_HOME)
    lat, lon, _ = home.to_geodetic(-12.0, 8.0, 0.0)
    rig.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS_ONLY,
                                                round(lat * 1e7), round(lon * 1e7), 4.0, 0, 0, 0, 0, 0, 0, 0, 0)
    rig.step(3)
    name, ned, vel, yaw = rig.nav.calls[-1]
    assert name == "target" and ned == pytest.approx((-12.0, 8.0, -4.0), abs=0.02) and vel is None
    rig.mav.set_position_target_global_int_send(0, 1, 1, M.MAV_FRAME_GLOBAL_INT, POS_ONLY,
                                                round(lat * 1e7), round(lon * 1e7), JEZERO_HOME[2] + 2.0,
                                                0, 0, 0, 0, 0, 0, 0, 0)
    rig.step(3)
    assert rig.nav.calls[-1][1] == pytest.approx((-12.0, 8.0, -2.0), abs=0.02)


# ---- GCS link loss on the wall clock -------------------------------------------------------------------

def _gcs_heartbeat(rig: Rig, mav_type=M.MAV_TYPE_GCS) -> None:
    rig.mav.heartbeat_send(mav_type, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    rig.step(1)


def test_link_loss_is_judged_on_the_wall_clock(rig):
    assert rig.nav.link_calls == []
    _gcs_heartbeat(rig, M.MAV_TYPE_QUADROTOR)             # not a ground station: the link is not up
    assert rig.nav.link_calls == []
    _gcs_heartbeat(rig)
    assert rig.nav.link_calls == [False]                  # link up
    # 100 s of SIMULATION time with the wall clock still (speedup "infinite"): no loss
    rig.step(50_000)
    assert rig.nav.link_calls == [False]
    # heartbeats every wall second keep it up
    for _ in range(10):
        rig.clock.t += 1.0
        _gcs_heartbeat(rig)
    assert rig.nav.link_calls == [False]
    rig.clock.t += 4.9
    rig.step(2)
    assert rig.nav.link_calls == [False]
    rig.clock.t += 0.2                                   # 5.1 s of wall time without a heartbeat
    got = rig.step(2)
    assert rig.nav.link_calls == [False, True]
    assert any("GCS link lost" in m.text for m in got if m.get_type() == "STATUSTEXT")
    rig.clock.t += 30.0
    rig.step(2)
    assert rig.nav.link_calls == [False, True]           # reported once
    _gcs_heartbeat(rig)
    assert rig.nav.link_calls == [False, True, False]
    assert any("regained" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")


def test_link_timeout_is_a_parameter(rig):
    rig.store.set("GCS_TIMEOUT", 2.0)
    _gcs_heartbeat(rig)
    rig.clock.t += 2.1
    rig.step(1)
    assert rig.nav.link_calls == [False, True]


def test_sim_time_does_not_matter_at_speedup_one_either(rig):
    """At --speedup 1 sim and wall time advance together: loss after the timeout of both."""
    _gcs_heartbeat(rig)
    for _ in range(int(6.0 * 1e6 / STEP_US / 100)):
        rig.clock.t += 100 * STEP_US / 1e6
        rig.step(100)
    assert rig.nav.link_calls == [False, True]


# ---- construction and robustness -----------------------------------------------------------------------

@pytest.mark.parametrize("text,match", [
    ("udp:10.0.0.1:14550", "only 127.0.0.1"),
    ("tcp:127.0.0.1:5760", "expected udp"),
    ("udp:127.0.0.1:port", "is not a number"),
    ("udp:127.0.0.1:70000", "out of range"),
    ("127.0.0.1:14550", "expected udp"),
])
def test_bad_out_address_is_a_clear_error(text, match):
    from test_gcs_endpoint_harness import FakeNav, gcs_store

    from autopilot.gcs import AddressError, GcsEndpoint
    with pytest.raises(AddressError, match=match):
        GcsEndpoint(FakeNav(), gcs_store(), out=text)


def test_udpin_address_answers_whoever_talks():
    import os

    from test_gcs_endpoint_harness import FakeNav, gcs_store

    from autopilot.gcs import GcsEndpoint
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    ep = GcsEndpoint(FakeNav(), gcs_store(), out="udpin:127.0.0.1:0")
    port = ep.local_address[1]
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
    try:
        client.mav.command_long_send(1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = None
        for k in range(200):
            ep.service((k + 1) * STEP_US)
            ack = client.recv_match(type="COMMAND_ACK", blocking=False) or ack
        assert ack is not None and ack.result == 0
    finally:
        ep.close()
        client.close()


def test_sysid_comes_from_the_parameter_table():
    from test_gcs_endpoint_harness import gcs_store
    store = gcs_store()
    store.set("SYSID_THISMAV", 7)
    with Rig(store=store) as rig:
        hb = rig.wait("HEARTBEAT")
        assert hb.get_srcSystem() == 7
        assert rig.command(M.MAV_CMD_NAV_LAND, target=1) == []
        assert results(rig.command(M.MAV_CMD_NAV_LAND, target=7)) == [0]


def test_a_navigator_exception_still_gets_one_failed_ack_and_the_link_lives(rig):
    def boom(mode):
        raise RuntimeError("navigator bug")
    rig.nav.set_mode = boom
    acks = rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    assert results(acks) == [4]
    assert any("internal error" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
    assert results(rig.command(M.MAV_CMD_NAV_LAND)) == [0]


def test_a_retry_with_other_parameters_is_a_new_command(rig):
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 4)) == [0] and rig.nav.mode == Mode.GUIDED
    assert results(rig.command(M.MAV_CMD_DO_SET_MODE, 1, 5, confirmation=1)) == [0]
    assert rig.nav.mode == Mode.LOITER


def test_home_defaults_to_the_navigators():
    from test_gcs_endpoint_harness import FakeNav
    nav = FakeNav()
    nav.home = Home(10.0, 20.0, 30.0)
    with Rig(nav=nav) as rig:
        rig.command(M.MAV_CMD_GET_HOME_POSITION)
        hp = [m for m in rig.received if m.get_type() == "HOME_POSITION"][-1]
        assert (hp.latitude, hp.longitude, hp.altitude) == (100_000_000, 200_000_000, 30_000)
