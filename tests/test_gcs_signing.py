"""Who may command the vehicle: MAVLink 2 signing (unsigned, forged and replayed messages refused and counted,
each cause announced once, the key never sent), SETUP_SIGNING, MAV_GCS_SYSID without signing, and a peer table
that fake source ports cannot empty of the commanding ground station.  Real endpoint, fake navigator, pymavlink
clients (their own signing implementation) on 127.0.0.1."""

from __future__ import annotations

import socket

import pytest
from test_gcs_endpoint_harness import FakeNav, M, Rig, gcs_store, mavutil

from autopilot.gcs.mavio import MAX_PEERS
from autopilot.gcs.signing import Signing, SigningKeyError, read_key_file, signing_time
from autopilot.vehicle_api import Mode

KEY = bytes(range(1, 33))
OTHER = bytes(range(100, 132))


def acks(rig: Rig, cmd: int, steps: int = 50) -> list:
    return [m for m in rig.collect(steps, "COMMAND_ACK") if m.command == cmd]


def texts(rig: Rig) -> list[str]:
    return [m.text for m in rig.received if m.get_type() == "STATUSTEXT"]


@pytest.fixture
def signed_rig():
    with Rig(signing=Signing(KEY)) as r:
        yield r


def test_signed_commands_accepted_and_the_vehicle_signs(signed_rig):
    rig = signed_rig
    rig.client.setup_signing(KEY, sign_outgoing=True)
    rig.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    assert [a.result for a in acks(rig, M.MAV_CMD_DO_SET_MODE)] == [0]
    assert rig.nav.mode == Mode.GUIDED
    hb = rig.wait("HEARTBEAT")
    assert hb.get_signed()                          # pymavlink verified our signature with the key
    assert rig.client.mav.signing.goodsig_count > 0 and rig.client.mav.signing.badsig_count == 0


def test_unsigned_forged_and_replayed_commands_are_refused(signed_rig):
    rig = signed_rig
    rig.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)     # unsigned
    assert acks(rig, M.MAV_CMD_COMPONENT_ARM_DISARM) == [] and not rig.nav.armed
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.ep.local_address[1]}", source_system=255)
    try:
        forger.setup_signing(OTHER, sign_outgoing=True)                                       # wrong key
        forger.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        rig.collect(20)
        assert not rig.nav.armed
        # a genuine signed frame, captured and sent again: the second copy is a replay
        rig.client.setup_signing(KEY, sign_outgoing=True)
        frame = rig.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0).pack(rig.mav)
        rig.raw(frame)
        assert [a.result for a in acks(rig, M.MAV_CMD_DO_SET_MODE)] == [0]
        rig.nav.mode = Mode.LOITER
        rig.raw(frame)
        assert acks(rig, M.MAV_CMD_DO_SET_MODE) == [] and rig.nav.mode == Mode.LOITER
        rig.raw(frame)
    finally:
        forger.close()
    rig.collect(20)
    assert rig.ep.refused["unsigned"] >= 1 and rig.ep.refused["forged"] == 1 and rig.ep.refused["replayed"] == 2
    said = texts(rig)
    for cause in ("unsigned", "forged", "replayed"):
        assert sum(cause in t for t in said) == 1, (cause, said)     # announced once each
    assert not any(KEY.hex() in t for t in said)


def test_a_forged_future_timestamp_does_not_lock_out_the_real_stream(signed_rig):
    """pymavlink's own check stores a stream's timestamp before verifying the signature; ours must not."""
    rig = signed_rig
    forger = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.ep.local_address[1]}", source_system=255,
                                        source_component=190)
    try:
        forger.setup_signing(OTHER, sign_outgoing=True, initial_timestamp=signing_time(4e9))   # year 2096
        forger.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
        rig.collect(20)
    finally:
        forger.close()
    rig.client.setup_signing(KEY, sign_outgoing=True)
    rig.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 0, 0, 0, 0, 0)
    assert [a.result for a in acks(rig, M.MAV_CMD_DO_SET_MODE)] == [0]


def test_the_key_is_never_sent(signed_rig):
    rig = signed_rig
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    raw.settimeout(0.0)
    rig.ep.link.peers[raw.getsockname()] = rig.clock()          # a peer that records the raw bytes
    rig.ep.link._refresh_dests(rig.clock())
    rig.client.setup_signing(KEY, sign_outgoing=True)
    rig.mav.setup_signing_send(1, 1, list(OTHER), signing_time(1.8e9))       # rotate the key
    rig.collect(200)
    data = b""
    while True:
        try:
            data += raw.recv(4096)
        except BlockingIOError:
            break
    raw.close()
    assert len(data) > 1000
    assert KEY not in data and OTHER not in data
    assert rig.ep.signing.key == OTHER


def test_setup_signing_turns_signing_on_and_off():
    with Rig() as rig:                                # signing off: anyone allowed to command may set a key
        rig.mav.setup_signing_send(1, 1, list(KEY), signing_time(1.8e9))
        rig.collect(20)
        assert rig.ep.signing.enabled
        assert any("signing on" in t for t in texts(rig))
        rig.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert acks(rig, M.MAV_CMD_COMPONENT_ARM_DISARM) == []           # now unsigned is refused
        rig.client.setup_signing(KEY, sign_outgoing=True)
        rig.mav.setup_signing_send(1, 1, [0] * 32, 0)                      # all zero: off
        rig.collect(20)
        assert not rig.ep.signing.enabled
        rig.client.mav.signing.sign_outgoing, rig.client.mav.signing.secret_key = False, None
        rig.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert [a.result for a in acks(rig, M.MAV_CMD_COMPONENT_ARM_DISARM)] == [0]


def test_key_file(tmp_path):
    f = tmp_path / "k"
    f.write_text(KEY.hex().upper() + "\n")
    assert read_key_file(f) == KEY
    for bad, why in (("abc", "64 hexadecimal"), ("zz" * 32, "not hexadecimal")):
        f.write_text(bad)
        with pytest.raises(SigningKeyError, match=why):
            read_key_file(f)
    with pytest.raises(SigningKeyError, match="cannot read"):
        read_key_file(tmp_path / "missing")
    s = Signing(KEY, key_file=f)
    s.set_key(OTHER)
    assert read_key_file(f) == OTHER and (f.stat().st_mode & 0o077) == 0


def test_gcs_sysid_limits_who_commands():
    store = gcs_store()
    store.set("MAV_GCS_SYSID", 200)
    with Rig(store=store) as rig:                    # the rig's client is system 255
        rig.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert [a.result for a in acks(rig, M.MAV_CMD_COMPONENT_ARM_DISARM)] == [M.MAV_RESULT_DENIED]
        assert not rig.nav.armed
        rig.mav.set_mode_send(1, 1, 4)                                              # SET_MODE message
        rig.mav.param_set_send(1, 1, b"SR_NAV_HZ", 1.0, M.MAV_PARAM_TYPE_REAL32)
        rig.collect(20)
        assert rig.nav.mode == Mode.LOITER and store.get("SR_NAV_HZ") != 1.0
        rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION,
                                  0, 0, 0, 0, 0, 0)                                  # telemetry: allowed
        assert [a.result for a in acks(rig, M.MAV_CMD_REQUEST_MESSAGE)] == [0]
        assert sum("MAV_GCS_SYSID 200" in t for t in texts(rig)) == 1
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{rig.ep.local_address[1]}", source_system=200)
        try:
            gcs.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            rig.collect(30)
        finally:
            gcs.close()
        assert rig.nav.armed and rig.ep.refused["not_gcs_sysid"] >= 3


def test_fake_source_ports_cannot_evict_the_ground_station():
    with Rig(FakeNav()) as rig:
        rig.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        rig.collect(5)
        fakes = []
        try:
            for _ in range(MAX_PEERS + 1):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("127.0.0.1", 0))
                s.sendto(b"\xfd\x00garbage", rig.ep.local_address)
                fakes.append(s)
                rig.collect(2)
            rig.received.clear()
            assert rig.wait("HEARTBEAT", steps=1000)         # the real ground station still hears the vehicle
        finally:
            for s in fakes:
                s.close()
