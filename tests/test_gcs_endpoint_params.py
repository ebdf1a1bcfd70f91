"""The vehicle's parameter table (autopilot/params.py) and the parameter protocol over the GCS endpoint:
list (paced), read by name and index, set with echo, refusal with the old value, save and load."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest
from test_gcs_endpoint_harness import M, Rig, gcs_store

from autopilot.control.gains import NonlinearGains
from autopilot.control.pid import PIDGains
from autopilot.params import ParamError, ParamFileError, ParamStore, vehicle_param_store


def p(default, units, lo, hi, mav_name=None):
    md = {"units": units, "min": lo, "max": hi, "source": "test"}
    if mav_name:
        md["mav_name"] = mav_name
    return field(default=default, metadata=md)


@dataclass(frozen=True)
class Widget:
    speed: float = p(2.0, "m/s", 0.1, 9.3, "WID_SPEED")
    count: int = p(3, "-", 1, 9, "WID_COUNT")
    radius: float = p(0.5, "m", 0.0, 5.0)          # no mav_name: derived from the prefix
    flag: bool = False                              # not a parameter

    def __post_init__(self):
        if self.radius > self.speed:
            raise ValueError("radius must not exceed speed")


def widget_store() -> ParamStore:
    s = gcs_store()
    s.add_component("widget", Widget(), prefix="WID")
    return s


# ---- the table ---------------------------------------------------------------------------------------

def test_vehicle_table_names_fit_mavlink_and_are_unique():
    s = vehicle_param_store()
    names = s.names()
    assert len(names) == len(set(names)) > 20
    assert all(len(n) <= 16 and n == n.upper() for n in names)
    for n in ("SYSID_THISMAV", "GCS_TIMEOUT", "SR_ATT_HZ", "NL_RATE_RP_KP", "NL_VEL_HOR_KI", "NL_MAX_TILT"):
        assert n in s, n
    for n in names:
        sp = s.spec(n)
        assert sp.lo <= sp.default <= sp.hi and math.isfinite(sp.default)


def test_gains_rebuild_with_a_changed_value():
    s = vehicle_param_store()
    g0: NonlinearGains = s.instance("gains")
    kp = s.get("NL_RATE_RP_KP")
    assert kp == g0.rate_rp.kp
    assert s.set("NL_RATE_RP_KP", kp * 1.5, save=False).ok
    g1 = s.instance("gains")
    assert isinstance(g1.rate_rp, PIDGains)
    assert g1.rate_rp.kp == pytest.approx(kp * 1.5) and g1.rate_rp.ki == g0.rate_rp.ki
    assert g1.rate_yaw == g0.rate_yaw and g1.crossover == g0.crossover
    r = s.set("NL_RATE_RP_KP", kp * 11.0, save=False)             # past the 10x sanity bound
    assert not r.ok and s.get("NL_RATE_RP_KP") == pytest.approx(kp * 1.5)


def test_component_validation_vetoes_a_value():
    s = widget_store()
    assert s.names()[-3:] == ["WID_SPEED", "WID_COUNT", "WID_RADIUS"]
    r = s.set("WID_RADIUS", 4.0, save=False)
    assert not r.ok and "radius must not exceed speed" in r.reason and s.get("WID_RADIUS") == 0.5
    assert not s.set("WID_COUNT", 2.5, save=False).ok            # integer field
    assert s.set("WID_COUNT", 4.0, save=False).ok and s.instance("widget").count == 4
    assert isinstance(s.instance("widget").count, int)


def test_bad_tables_are_refused():
    @dataclass(frozen=True)
    class Long:
        a: float = p(1.0, "-", 0, 2, "A_VERY_LONG_PARAMETER_NAME")

    @dataclass(frozen=True)
    class NoRange:
        a: float = 1.0

    s = gcs_store()
    with pytest.raises(ParamError, match="longer than 16"):
        s.add_component("long", Long())
    with pytest.raises(ParamError, match="no min/max"):
        s.add_component("norange", NoRange(), prefix="NR")
    s.add_component("w1", Widget(), prefix="WID")
    with pytest.raises(ParamError, match="duplicate parameter name 'WID_SPEED'"):
        s.add_component("w2", Widget(), prefix="WID")
    with pytest.raises(ParamError, match="added twice"):
        s.add_component("w1", Widget(), prefix="OTHER")


def test_on_change_listeners_and_veto():
    s = widget_store()
    seen = []
    s.on_change(lambda spec, v: seen.append((spec.name, v)))

    def veto(spec, v):
        if v > 8.0:
            raise ValueError("too fast for the widget")
    s.on_change(veto)
    assert s.set("WID_SPEED", 3.0, save=False).ok
    r = s.set("WID_SPEED", 9.0, save=False)
    assert not r.ok and "too fast" in r.reason and s.get("WID_SPEED") == 3.0
    assert seen == [("WID_SPEED", 3.0), ("WID_SPEED", 9.0), ("WID_SPEED", 3.0)]   # told of the restore


def test_save_and_load_round_trip(tmp_path):
    path = tmp_path / "params.parm"
    s = widget_store()
    assert s.load(path) == 0 and s.path == path           # no file yet: defaults, saved there from now on
    assert s.set("WID_SPEED", 4.25).ok
    text = path.read_text()
    assert "WID_SPEED,4.25" in text and "SYSID_THISMAV,1" in text
    s2 = widget_store()
    assert s2.load(path) == len(s2)               # every parameter is in the file
    assert s2.get("WID_SPEED") == 4.25 and s2.instance("widget").speed == 4.25


def test_load_applies_values_together(tmp_path):
    """speed 0.3 with the old radius 0.5 is refused by Widget; with the new radius 0.2 it is fine."""
    path = tmp_path / "both.parm"
    path.write_text("WID_SPEED,0.3\nWID_RADIUS,0.2\n")
    s = widget_store()
    told = []
    s.on_change(lambda spec, v: told.append(spec.name))
    assert s.load(path) == 2
    assert s.instance("widget") == Widget(speed=0.3, radius=0.2)
    assert sorted(told) == ["WID_RADIUS", "WID_SPEED"]


def test_load_accepts_mavproxy_whitespace_format(tmp_path):
    path = tmp_path / "mav.parm"
    path.write_text("# saved by MAVProxy\nWID_SPEED       5.5\nWID_COUNT 7  # comment\n\n")
    s = widget_store()
    assert s.load(path) == 2 and s.get("WID_SPEED") == 5.5 and s.get("WID_COUNT") == 7


@pytest.mark.parametrize("text,match", [
    ("WID_SPEED,fast\n", r":2: WID_SPEED: 'fast' is not a number"),
    ("WID_SPEED,2\nNO_SUCH,1\n", r":3: unknown parameter 'NO_SUCH'"),
    ("WID_SPEED,50\n", r":2: WID_SPEED=50 outside \[0.1, 9.3\]"),
    ("WID_SPEED\n", r":2: expected NAME,VALUE"),
    ("WID_SPEED,1\nWID_RADIUS,2\n", r"values refused by widget"),
    ("WID_SPEED,nan\n", r"finite"),
], ids=["not-a-number", "unknown", "range", "shape", "combination", "nan"])
def test_corrupt_file_is_a_clear_error_and_keeps_defaults(tmp_path, text, match):
    path = tmp_path / "bad.parm"
    path.write_text("WID_COUNT,5\n" + text)
    s = widget_store()
    with pytest.raises(ParamFileError, match=match):
        s.load(path)
    assert s.get("WID_COUNT") == 3 and s.get("WID_SPEED") == 2.0 and s.path is None


def test_binary_file_is_a_clear_error(tmp_path):
    path = tmp_path / "bin.parm"
    path.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(ParamFileError, match="bin.parm"):
        widget_store().load(path)


# ---- the protocol ------------------------------------------------------------------------------------

@pytest.fixture
def rig(tmp_path):
    s = widget_store()
    s.load(tmp_path / "params.parm")
    with Rig(store=s) as r:
        yield r


def values(msgs):
    return [m for m in msgs if m.get_type() == "PARAM_VALUE"]


def test_param_request_list_streams_all_paced(rig):
    n = len(rig.store)
    rig.mav.param_request_list_send(1, 1)
    first = values(rig.step(1))
    assert 0 < len(first) <= 4                          # paced: GCS_PARAM_PACE per control step
    got = first + values(rig.step(50))
    assert sorted(m.param_index for m in got) == list(range(n))
    assert all(m.param_count == n and m.param_type == M.MAV_PARAM_TYPE_REAL32 for m in got)
    by_name = {m.param_id: m.param_value for m in got}
    assert by_name["WID_SPEED"] == 2.0 and by_name["SYSID_THISMAV"] == 1.0


def test_param_request_read_by_name_and_index(rig):
    rig.mav.param_request_read_send(1, 1, b"WID_COUNT", -1)
    pv = rig.wait("PARAM_VALUE")
    assert (pv.param_id, pv.param_value, pv.param_index) == ("WID_COUNT", 3.0, rig.store.index("WID_COUNT"))
    rig.mav.param_request_read_send(1, 1, b"", 0)
    assert rig.wait("PARAM_VALUE").param_id == rig.store.names()[0]
    rig.mav.param_request_read_send(1, 1, b"NOPE", -1)
    got = rig.step(3)
    assert values(got) == [] and any("NOPE" in m.text for m in got if m.get_type() == "STATUSTEXT")
    rig.mav.param_request_read_send(1, 1, b"", 999)
    assert values(rig.step(3)) == []


def test_param_set_echo_apply_and_save(rig):
    changes = []
    rig.store.on_change(lambda spec, v: changes.append((spec.name, v)))
    rig.mav.param_set_send(1, 1, b"WID_SPEED", 6.5, M.MAV_PARAM_TYPE_REAL32)
    pv = rig.wait("PARAM_VALUE")
    assert (pv.param_id, pv.param_value) == ("WID_SPEED", 6.5)
    assert changes == [("WID_SPEED", 6.5)] and rig.store.instance("widget").speed == 6.5
    assert "WID_SPEED,6.5" in rig.store.path.read_text()


def test_param_set_refused_answers_old_value_and_says_why(rig):
    rig.mav.param_set_send(1, 1, b"WID_SPEED", 99.0, M.MAV_PARAM_TYPE_REAL32)
    got = rig.step(3)
    assert [(m.param_id, m.param_value) for m in values(got)] == [("WID_SPEED", 2.0)]
    assert any("outside" in m.text for m in got if m.get_type() == "STATUSTEXT")
    rig.mav.param_set_send(1, 1, b"WID_RADIUS", 3.0, M.MAV_PARAM_TYPE_REAL32)      # vetoed by Widget
    got = rig.step(3)
    assert [(m.param_id, m.param_value) for m in values(got)] == [("WID_RADIUS", 0.5)]
    rig.mav.param_set_send(1, 1, b"WID_SPEED", math.nan, M.MAV_PARAM_TYPE_REAL32)
    assert [m.param_value for m in values(rig.step(3))] == [2.0]
    rig.mav.param_set_send(1, 1, b"UNKNOWN_P", 1.0, M.MAV_PARAM_TYPE_REAL32)
    got = rig.step(3)
    assert values(got) == [] and any("UNKNOWN_P" in m.text for m in got if m.get_type() == "STATUSTEXT")
    assert rig.store.get("WID_SPEED") == 2.0 and not rig.store.path.exists()     # nothing changed, nothing saved


def test_param_set_float32_value_at_the_range_edge_is_accepted(rig):
    rig.mav.param_set_send(1, 1, b"WID_SPEED", 9.3, M.MAV_PARAM_TYPE_REAL32)    # float32(9.3) > 9.3
    pv = rig.wait("PARAM_VALUE")
    assert pv.param_value == pytest.approx(9.3) and rig.store.get("WID_SPEED") == pytest.approx(9.3)


def test_param_set_for_another_vehicle_is_ignored(rig):
    rig.mav.param_set_send(7, 1, b"WID_SPEED", 3.0, M.MAV_PARAM_TYPE_REAL32)
    assert values(rig.step(3)) == [] and rig.store.get("WID_SPEED") == 2.0


def test_bind_hands_the_rebuilt_component_to_its_owner():
    s = widget_store()
    got = []
    s.bind("widget", got.append)

    def picky(w: Widget) -> None:
        if w.count == 9:
            raise ValueError("the widget cannot count to 9")
    s.bind("widget", picky)
    assert s.set("WID_SPEED", 3.0, save=False).ok
    assert got == [Widget(speed=3.0)]
    assert s.set("SR_ATT_HZ", 5.0, save=False).ok and len(got) == 1         # another component
    r = s.set("WID_COUNT", 9, save=False)
    assert not r.ok and "count to 9" in r.reason and s.get("WID_COUNT") == 3
    assert got[-1] == Widget(speed=3.0)                                     # told of the restore
    with pytest.raises(ParamError, match="unknown component"):
        s.bind("nope", got.append)


def test_preflight_storage_writes_and_reads_the_parameter_file(tmp_path):
    """MAV_CMD_PREFLIGHT_STORAGE p1 = 1 writes every value to the store's file, p1 = 0 reads it back (a bad
    file is refused with FAILED and the values in force kept), 2 is unsupported, NaN denied; without a
    file the write FAILS with a reason."""
    with Rig(store=widget_store()) as rig:
        (ack,) = rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, 1)
        assert ack.result == M.MAV_RESULT_FAILED
        assert any("no parameter file" in m.text for m in rig.received if m.get_type() == "STATUSTEXT")
    path = tmp_path / "params.parm"
    store = widget_store()
    store.load(path)
    with Rig(store=store) as rig:
        assert store.set("WID_SPEED", 4.0, save=False).ok and not path.exists()
        (ack,) = rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, 1)
        assert ack.result == M.MAV_RESULT_ACCEPTED and "WID_SPEED,4\n" in path.read_text()
        path.write_text(path.read_text().replace("WID_SPEED,4\n", "WID_SPEED,5.5\n"))
        (ack,) = rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, 0)
        assert ack.result == M.MAV_RESULT_ACCEPTED and store.get("WID_SPEED") == 5.5
        path.write_text("WID_SPEED,oops\n")
        (ack,) = rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, 0)
        assert ack.result == M.MAV_RESULT_FAILED and store.get("WID_SPEED") == 5.5
        assert [a.result for a in rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, 2)] == [M.MAV_RESULT_UNSUPPORTED]
        assert [a.result for a in rig.command(M.MAV_CMD_PREFLIGHT_STORAGE, math.nan)] == [M.MAV_RESULT_DENIED]
