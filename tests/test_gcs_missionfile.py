"""Mission files: QGC WPL 110, QGC .plan and offsets parse, round-trip and refuse bad input with the line."""

import math

import pytest

from gcs_tools import geo
from gcs_tools import missionfile as mf

HOME = (18.4447, 77.4508, -2569.0)


def test_offsets_convert_on_the_mars_sphere():
    o = mf.parse_offsets("MARS-GCS OFFSETS 1\ntakeoff 3\nwaypoint 100 -50 4 2  # corner\nspeed 1.5\nland\n")
    m = o.to_items(HOME)
    assert [it.command for it in m.items] == [22, 16, 178, 21]
    wp = m.items[1]
    n, e = geo.latlon_to_offset(HOME, wp.lat, wp.lon)
    assert n == pytest.approx(100.0, abs=1e-6) and e == pytest.approx(-50.0, abs=1e-6)
    assert wp.alt == 4.0 and wp.param1 == 2.0 and wp.frame == 3
    # 100 m north is 100/R rad of latitude on Mars (not Earth's radius)
    assert wp.lat - HOME[0] == pytest.approx(math.degrees(100.0 / 3_396_190.0), rel=1e-12)
    assert m.items[2].param2 == 1.5


def test_wpl_and_plan_round_trip(tmp_path):
    m = mf.load("missions/default.plan")
    assert m.items[0].command == 22 and sum(it.command == 16 for it in m.items) >= 4
    for name in ("a.plan", "a.txt"):
        mf.save(m, tmp_path / name)
        m2 = mf.load(tmp_path / name)
        assert [(i.command, i.frame) for i in m2.items] == [(i.command, i.frame) for i in m.items]
        for a, b in zip(m.items, m2.items, strict=True):
            assert a.lat == pytest.approx(b.lat, abs=1e-8) and a.alt == pytest.approx(b.alt)
    assert mf.load(tmp_path / "a.txt").home_at_seq0


@pytest.mark.parametrize("text,what", [
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t95\t0\t0\t1\n", "line 2: latitude"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n", "line 2: expected 12 fields"),
    ("QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t1\t2\t3\t1\n", "line 2: seq 1 out of order"),
    ("QGC WPL 120\n", "unsupported WPL version"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\tabc\t2\t3\t1\n", "line 2: latitude 'abc' is not a number"),
    ('{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem"}]}}', "ComplexItem"),
    ('{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "params": [1]}]}}',
     "params must be a list of 7"),
    ('{"fileType": "Plan", "mission": ', "invalid JSON at line 1"),
    ("MARS-GCS OFFSETS 1\nhover 3\n", "line 2: unknown command"),
    ("MARS-GCS OFFSETS 1\nwaypoint 1 2\n", "takes 3 or 4 numbers"),
    ("MARS-GCS OFFSETS 1\nwaypoint 1 2 -3\n", "height must be positive"),
    ("MARS-GCS OFFSETS 1\nwaypoint 1 nan 3\n", "must be finite"),
    ("MARS-GCS OFFSETS 1\n# nothing\n", "holds no commands"),
    ("just some text\n", "not a mission file"),
])
def test_bad_files_name_the_line_and_reason(tmp_path, text, what):
    p = tmp_path / "m.txt"
    p.write_text(text)
    with pytest.raises(mf.MissionFileError, match=what):
        mf.load(p)


def test_binary_file_is_refused(tmp_path):
    p = tmp_path / "m.plan"
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(mf.MissionFileError, match="cannot read"):
        mf.load(p)


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    from gcs_tools.cli import main

    p = tmp_path / "m.txt"
    p.write_text("nope\n")
    assert main(["upload", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "not a mission file" in err and "\n" not in err
    assert main(["fly", "missions/default.plan", "--connect", "udpin:127.0.0.1"]) == 2
    assert "bad --connect" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["mode"])
    assert e.value.code == 2
