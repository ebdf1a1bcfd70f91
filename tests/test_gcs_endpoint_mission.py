"""GCS endpoint mission protocol, vehicle side: upload (normal, early, out of order, repeated, legacy float
items, timeouts and retries on the wall clock, refused items keeping the old mission), download (also
pipelined), clear, set current, count 0, mission types."""

from __future__ import annotations

import pytest
from test_gcs_endpoint_harness import M, Rig

from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.vehicle_api import MissionItem

HOME = Home(*JEZERO_HOME)


@pytest.fixture
def rig():
    with Rig() as r:
        yield r


def wp(seq: int, n: float, e: float, h: float = 5.0, cmd: int = 16, frame: int = 3, mission_type: int = 0):
    lat, lon, _ = HOME.to_geodetic(n, e, 0.0)
    return dict(seq=seq, frame=frame, command=cmd, current=0, autocontinue=1, param1=0.0, param2=0.5,
                param3=0.0, param4=float("nan"), x=round(lat * 1e7), y=round(lon * 1e7), z=h,
                mission_type=mission_type)


MISSION = [wp(0, 0, 0, 0), wp(1, 0, 0, 3, cmd=22), wp(2, 10, 0), wp(3, 10, 10), wp(4, 0, 10), wp(5, 0, 0, 0, 21)]


def send_item(rig: Rig, it: dict) -> None:
    rig.mav.mission_item_int_send(1, 1, it["seq"], it["frame"], it["command"], it["current"], it["autocontinue"],
                                  it["param1"], it["param2"], it["param3"], it["param4"], it["x"], it["y"],
                                  it["z"], it["mission_type"])


def send_float_item(rig: Rig, it: dict) -> None:
    rig.mav.mission_item_send(1, 1, it["seq"], it["frame"], it["command"], it["current"], it["autocontinue"],
                              it["param1"], it["param2"], it["param3"], it["param4"], it["x"] / 1e7,
                              it["y"] / 1e7, it["z"], it["mission_type"])


def requests(msgs, mission_type=0):
    return [m.seq for m in msgs if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST")
            and m.mission_type == mission_type]


def acks(msgs):
    return [(m.type, m.mission_type) for m in msgs if m.get_type() == "MISSION_ACK"]


def upload(rig: Rig, items: list[dict], mission_type: int = 0) -> list:
    """The client's side of an upload, answering each request; returns every message seen."""
    rig.mav.mission_count_send(1, 1, len(items), mission_type)
    seen = []
    for _ in range(400):
        got = rig.step()
        seen += got
        for m in got:
            if m.get_type() == "MISSION_REQUEST_INT" and m.mission_type == mission_type:
                send_item(rig, items[m.seq])
            if m.get_type() == "MISSION_ACK":
                return seen
    raise AssertionError("no MISSION_ACK")


def test_upload_normal(rig):
    seen = upload(rig, MISSION)
    assert requests(seen) == list(range(6))
    assert acks(seen) == [(0, 0)]
    ack = [m for m in seen if m.get_type() == "MISSION_ACK"][0]
    assert ack.target_system == 255 and ack.target_component == 190
    got = rig.nav.missions[0]
    assert [i.command for i in got] == [16, 22, 16, 16, 16, 21]
    assert got[2].x == MISSION[2]["x"] and got[2].z == 5.0 and got[2].param2 == 0.5
    assert rig.nav.calls.count(("set_mission", 0, 6)) == 1


def test_upload_items_early_all_at_once(rig):
    """A client that does not wait for requests: items in order are taken as they come."""
    rig.mav.mission_count_send(1, 1, len(MISSION), 0)
    for it in MISSION:
        send_item(rig, it)
    seen = rig.step(20)
    assert acks(seen) == [(0, 0)]
    assert len(rig.nav.missions[0]) == 6


def test_upload_item_ahead_of_sequence_is_ignored_and_expected_rerequested(rig):
    rig.mav.mission_count_send(1, 1, 3, 0)
    assert requests(rig.step(2)) == [0]
    send_item(rig, MISSION[2])                     # early: seq 2 while 0 is expected
    assert requests(rig.step(2)) == [0]
    send_item(rig, MISSION[0])
    assert requests(rig.step(2)) == [1]
    send_item(rig, MISSION[2])                     # out of order again
    assert requests(rig.step(2)) == [1]
    send_item(rig, MISSION[1])
    assert requests(rig.step(2)) == [2]
    send_item(rig, MISSION[2])
    assert acks(rig.step(2)) == [(0, 0)]
    assert [i.seq for i in rig.nav.missions[0]] == [0, 1, 2]
    assert [i.command for i in rig.nav.missions[0]] == [16, 22, 16]


def test_upload_repeated_items_are_ignored(rig):
    rig.mav.mission_count_send(1, 1, 3, 0)
    rig.step(2)
    send_item(rig, MISSION[0])
    assert requests(rig.step(2)) == [1]
    send_item(rig, MISSION[0])                     # duplicate of the item just taken: request 1 already out
    assert requests(rig.step(2)) == []
    send_item(rig, MISSION[1])
    send_item(rig, MISSION[0])                     # an older repeat: ignored, expected (2) asked again
    got = rig.step(2)
    assert requests(got) == [2, 2]
    send_item(rig, MISSION[2])
    send_item(rig, MISSION[2])                     # repeat of the last item after the ACK: ACK again
    got = rig.step(3)
    assert acks(got) == [(0, 0), (0, 0)]
    assert [i.seq for i in rig.nav.missions[0]] == [0, 1, 2]
    assert rig.nav.calls.count(("set_mission", 0, 3)) == 1


def test_upload_timeouts_retry_then_cancel_keeping_the_old_mission(rig):
    upload(rig, MISSION[:2])
    old = rig.nav.missions[0]
    rig.mav.mission_count_send(1, 1, 4, 0)
    rig.step(2)
    send_item(rig, MISSION[0])
    assert requests(rig.step(2)) == [1]
    # silence: the request is repeated every timeout_s (250 ms, PX4's retry timeout) of WALL time (simulation
    # time alone does nothing), until retries x timeout_s (5 s) pass without progress
    mp = rig.ep.missions
    assert (mp.timeout_s, mp.retries) == (0.25, 20)
    assert requests(rig.step(2000)) == []
    retried = []
    for _ in range(mp.retries):
        rig.clock.t += mp.timeout_s + 0.01
        retried += requests(rig.step(2))
    assert retried == [1] * mp.retries
    rig.clock.t += mp.timeout_s + 0.01
    got = rig.step(2)
    assert acks(got) == [(M.MAV_MISSION_OPERATION_CANCELLED, 0)]
    assert any("timed out" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert rig.nav.missions[0] == old
    send_item(rig, MISSION[1])                     # too late: idle again, nothing happens
    assert acks(rig.step(3)) == [] and rig.nav.missions[0] == old
    # an answer within the timeout resets the retry count: a slow client still completes
    rig.mav.mission_count_send(1, 1, 3, 0)
    for seq in range(3):
        rig.clock.t += mp.timeout_s * (mp.retries - 1)
        rig.step(1)
        send_item(rig, MISSION[seq])
        rig.step(1)
    assert len(rig.nav.missions[0]) == 3


@pytest.mark.parametrize("bad,code", [
    (dict(command=31000), M.MAV_MISSION_UNSUPPORTED),
    (dict(frame=1), M.MAV_MISSION_UNSUPPORTED_FRAME),
    (dict(x=950_000_000), M.MAV_MISSION_INVALID_PARAM5_X),
    (dict(z=500.0), M.MAV_MISSION_INVALID_PARAM7),
], ids=["command", "frame", "latitude", "altitude"])
def test_invalid_item_is_refused_with_its_result_and_the_old_mission_kept(rig, bad, code):
    upload(rig, MISSION)
    old = list(rig.nav.missions[0])
    items = [dict(it) for it in MISSION]
    items[3].update(bad)
    seen = upload(rig, items)
    assert acks(seen) == [(code, 0)]
    assert requests(seen) == [0, 1, 2, 3]                          # the upload stopped at the bad item
    assert rig.nav.missions[0] == old
    texts = [m.text for m in seen if m.get_type() == "STATUSTEXT"]
    assert any("item 3" in t for t in texts)
    send_item(rig, MISSION[4])                                     # the session is over
    assert acks(rig.step(3)) == [] and rig.nav.missions[0] == old


def test_legacy_float_mission_item_is_converted(rig):
    rig.mav.mission_count_send(1, 1, 3, 0)
    for _ in range(30):
        for m in rig.step():
            if m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
                send_float_item(rig, MISSION[m.seq])
    got = rig.nav.missions[0]
    assert len(got) == 3
    # float32 lat/lon: within ~2e-6 deg of the integer value
    assert abs(got[2].x - MISSION[2]["x"]) < 30 and abs(got[2].y - MISSION[2]["y"]) < 30
    assert isinstance(got[2].x, int)
    kinds = {m.get_type() for m in rig.received if m.get_type().startswith("MISSION_REQUEST")}
    assert "MISSION_REQUEST" in kinds           # after a float item the vehicle asks in the legacy form


def test_count_zero_clears(rig):
    upload(rig, MISSION)
    rig.mav.mission_count_send(1, 1, 0, 0)
    assert acks(rig.step(2)) == [(0, 0)]
    assert rig.nav.missions[0] == []


def test_download_and_pipelined_requests(rig):
    upload(rig, MISSION)
    rig.nav.current = 2
    rig.mav.mission_request_list_send(1, 1, 0)
    cnt = rig.wait("MISSION_COUNT")
    assert cnt.count == 6 and cnt.mission_type == 0 and cnt.target_system == 255
    for seq in (0, 1, 2, 3, 4, 5, 3, 3):            # pipelined and repeated
        rig.mav.mission_request_int_send(1, 1, seq, 0)
    got = [m for m in rig.step(5) if m.get_type() == "MISSION_ITEM_INT"]
    assert [m.seq for m in got] == [0, 1, 2, 3, 4, 5, 3, 3]
    assert [m.current for m in got[:6]] == [0, 0, 1, 0, 0, 0]
    assert got[3].x == MISSION[3]["x"] and got[3].y == MISSION[3]["y"] and got[3].command == 16
    rig.mav.mission_request_send(1, 1, 2, 0)         # legacy float request
    item = rig.wait("MISSION_ITEM")
    assert item.x == pytest.approx(MISSION[2]["x"] / 1e7) and item.z == 5.0
    rig.mav.mission_request_int_send(1, 1, 6, 0)     # past the end
    assert acks(rig.step(2)) == [(M.MAV_MISSION_INVALID_SEQUENCE, 0)]
    rig.mav.mission_ack_send(1, 1, 0, 0)             # MAVSDK's closing ACK: nothing to answer
    assert acks(rig.step(2)) == []


def test_download_empty_mission_answers_count_zero(rig):
    rig.mav.mission_request_list_send(1, 1, 0)
    assert rig.wait("MISSION_COUNT").count == 0


def test_clear_all(rig):
    upload(rig, MISSION)
    rig.mav.mission_clear_all_send(1, 1, 0)
    assert acks(rig.step(2)) == [(0, 0)]
    assert rig.nav.missions[0] == []


def test_set_current_message_and_mission_current(rig):
    upload(rig, MISSION)
    rig.mav.mission_set_current_send(1, 1, 3)
    mc = rig.wait("MISSION_CURRENT", lambda m: m.seq == 3)
    assert mc.total == 6
    assert rig.nav.current == 3
    rig.mav.mission_set_current_send(1, 1, 42)
    got = rig.step(3)
    assert any("42" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert rig.nav.current == 3


def test_fence_is_stored_separately_and_rally_refused_cleanly(rig):
    upload(rig, MISSION)
    fence = [dict(wp(i, 20 * (i % 2), 20 * (i // 2), 0, cmd=5001, frame=0, mission_type=1), param1=4.0)
             for i in range(4)]
    seen = upload(rig, fence, mission_type=1)
    assert acks(seen) == [(0, 1)]
    assert len(rig.nav.missions[1]) == 4 and len(rig.nav.missions[0]) == 6
    rig.mav.mission_request_list_send(1, 1, 1)
    assert rig.wait("MISSION_COUNT").count == 4
    rally = [wp(0, 5, 5, 10, cmd=5100, mission_type=2)]
    seen = upload(rig, rally, mission_type=2)
    assert acks(seen) == [(M.MAV_MISSION_UNSUPPORTED, 2)]
    assert rig.nav.missions[2] == []
    rig.mav.mission_count_send(1, 1, 3, 7)                 # no such mission type
    assert acks(rig.step(2)) == [(M.MAV_MISSION_UNSUPPORTED, 7)]
    rig.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL)
    assert acks(rig.step(2)) == [(0, M.MAV_MISSION_TYPE_ALL)]
    assert rig.nav.missions[0] == [] and rig.nav.missions[1] == []


def test_second_uploader_is_denied_while_one_is_in_progress(rig):
    rig.mav.mission_count_send(1, 1, 3, 0)
    rig.step(2)
    other = rig.client.mav
    other.srcSystem = 254
    other.mission_count_send(1, 1, 2, 0)
    got = rig.step(2)
    denied = [m for m in got if m.get_type() == "MISSION_ACK"]
    assert [(m.type, m.target_system) for m in denied] == [(M.MAV_MISSION_DENIED, 254)]
    other.srcSystem = 255
    for it in MISSION[:3]:
        send_item(rig, it)
    assert acks(rig.step(3)) == [(0, 0)]


def test_mission_for_another_vehicle_is_ignored(rig):
    rig.mav.mission_count_send(2, 1, 3, 0)
    assert requests(rig.step(3)) == []
    rig.mav.mission_clear_all_send(3, 0, 0)
    assert acks(rig.step(3)) == []


def test_validate_receives_items_as_mission_items(rig):
    seen_items: list[MissionItem] = []
    orig = rig.nav.validate_item
    rig.nav.validate_item = lambda it: (seen_items.append(it), orig(it))[1]
    upload(rig, MISSION[:2])
    assert [type(i) for i in seen_items] == [MissionItem, MissionItem]
    assert seen_items[1].command == 22 and seen_items[1].z == 3.0 and seen_items[1].frame == 3


def test_upload_and_refusal_with_the_real_navigator():
    """The same protocol against autopilot.navigation's Navigator (its own validation), no flight."""
    import types
    nav_mod = pytest.importorskip("autopilot.navigation.navigator")
    nav = nav_mod.Navigator(types.SimpleNamespace(), home=HOME)
    with Rig(nav=nav) as rig:
        seen = upload(rig, MISSION)
        assert acks(seen) == [(0, 0)]
        old = nav.mission(0)
        assert [i.command for i in old] == [16, 22, 16, 16, 16, 21]
        bad = [dict(it) for it in MISSION]
        bad[2]["command"] = 31000                       # not a command the executor knows
        seen = upload(rig, bad)
        assert acks(seen)[0][0] != 0 and nav.mission(0) == old
        rig.mav.mission_request_list_send(1, 1, 0)
        assert rig.wait("MISSION_COUNT").count == 6


def test_partial_lists_are_refused_cleanly(rig):
    upload(rig, MISSION)
    rig.mav.mission_write_partial_list_send(1, 1, 1, 2, 0)
    assert acks(rig.step(2)) == [(M.MAV_MISSION_UNSUPPORTED, 0)]
    assert len(rig.nav.missions[0]) == 6
