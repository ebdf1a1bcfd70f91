"""Issue 6: the parameter files that ``--out`` writes are read back by ``--params FILE`` on every command
(``sitl.analysis`` trim / linearize / fit / openloop / params, ``sitl.scenarios run``, ``sitl.demo``), and
the fitter's search box keeps each parameter's sign."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sitl import params as P
from sitl.analysis.__main__ import main as analysis_main
from sitl.analysis.fit import search_bounds


def run_main(main, argv, capsys):
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def _json(main, argv, capsys):
    rc, out, err = run_main(main, argv, capsys)
    assert rc == 0, err
    return json.loads(out)


def test_params_out_is_what_params_reads(tmp_path, capsys):
    f = tmp_path / "p.json"
    listed = _json(analysis_main, ["params", "--set", "mass=1.9", "--set", "air_density=0.015", "--out", str(f),
                                   "--json"], capsys)
    again = _json(analysis_main, ["params", "--params", str(f), "--json"], capsys)
    assert {k: v["value"] for k, v in again.items()} == {k: v["value"] for k, v in listed.items()}
    assert again["mass"]["value"] == 1.9 and again["air_density"]["value"] == 0.015
    # --density and --set apply on top of the file, in that order
    top = _json(analysis_main, ["params", "--params", str(f), "--density", "0.016", "--set", "mass=1.7", "--json"],
                capsys)
    assert top["air_density"]["value"] == 0.016 and top["mass"]["value"] == 1.7
    both = _json(analysis_main, ["params", "--params", str(f), "--density", "0.016", "--set", "air_density=0.017",
                                 "--json"], capsys)
    assert both["air_density"]["value"] == 0.017


@pytest.mark.parametrize("cmd", ["trim", "linearize"])
def test_every_analysis_command_flies_the_file_it_is_given(tmp_path, capsys, cmd):
    f = tmp_path / "p.json"
    sets = ["--set", "mass=1.9", "--set", "flap_time_constant=0.3"]
    run_main(analysis_main, ["params", *sets, "--out", str(f), "--json"], capsys)
    from_file = _json(analysis_main, [cmd, "--params", str(f), "--json"], capsys)
    from_sets = _json(analysis_main, [cmd, *sets, "--json"], capsys)
    nominal = _json(analysis_main, [cmd, "--json"], capsys)
    assert from_file == from_sets and from_file != nominal


def test_a_demonstrator_dump_turns_the_ingenuity_preset_into_the_demonstrator(tmp_path, capsys):
    f = tmp_path / "demo.json"
    run_main(analysis_main, ["params", "--vehicle", "demonstrator", "--out", str(f), "--json"], capsys)
    assert P.load("ingenuity", params_file=f) == P.preset("demonstrator")
    assert P.file_overrides(f, "demonstrator") == []          # nothing differs from its own preset


def test_scenario_and_demo_read_the_file(tmp_path, capsys, monkeypatch):
    """``scenarios run --params`` passes the file's differences from the preset to the plant like --set
    (before the --set options); a scenario's own environment defaults (the gust) survive a full dump."""
    from sitl.scenarios import __main__ as scen

    f = tmp_path / "p.json"
    run_main(analysis_main, ["params", "--set", "mass=1.9", "--out", str(f), "--json"], capsys)
    seen = {}

    def fake_run(name, controller, vehicle, seed, sets, plot, **kw):
        seen["sets"] = list(sets)
        v, e = P.load(vehicle, sets)
        return {"mass": v.mass, "_log": None}

    monkeypatch.setattr("sitl.scenarios.run.run_scenario", fake_run)
    rc, out, err = run_main(scen.main, ["run", "complex-gust", "--params", str(f), "--set", "mass=1.8", "--json"],
                            capsys)
    assert rc == 0, err
    assert seen["sets"] == ["mass=1.9", "mass=1.8"] and json.loads(out)["mass"] == 1.8
    rc, out, _ = run_main(scen.main, ["run", "complex-gust", "--params", str(f), "--json"], capsys)
    assert json.loads(out)["mass"] == 1.9 and not any(s.startswith("gust_") for s in seen["sets"])


def test_bad_parameter_files_are_one_line_errors(tmp_path, capsys):
    cases = {"notjson.json": b"{", "list.json": b"[1]", "latin1.json": b'{"vehicle": {"mass": "\xe9"}}',
             "unknown.json": b'{"vehicle": {"warp": 1}}', "text.json": b'{"vehicle": {"mass": "1.9"}}',
             "range.json": b'{"vehicle": {"mass": -1}}', "block.json": b'{"vehicle": 3}',
             "extra.json": b'{"vehicle": {}, "x": {}}'}
    for name, raw in cases.items():
        f = tmp_path / name
        f.write_bytes(raw)
        for argv in (["trim", "--params", str(f)], ["params", "--params", str(f)]):
            rc, _, err = run_main(analysis_main, argv, capsys)
            assert rc == 2 and len(err.strip().splitlines()) == 1 and err.startswith("error:"), (name, err)
    rc, _, err = run_main(analysis_main, ["trim", "--params", str(tmp_path / "absent.json")], capsys)
    assert rc == 2 and "cannot read parameter file" in err


def test_fit_search_box_keeps_the_sign_of_each_parameter():
    x0 = np.array([2.0, -0.054, 0.0, -1.0])
    lo, hi = search_bounds(x0, np.full(4, -10.0), np.full(4, 10.0))
    np.testing.assert_allclose(lo, [0.5, -0.216, -0.75, -4.0])
    np.testing.assert_allclose(hi, [8.0, -0.0135, 3.0, -0.25])
    assert np.all(np.sign(lo[[0, 1, 3]]) == np.sign(x0[[0, 1, 3]]))
    assert np.all(np.sign(hi[[0, 1, 3]]) == np.sign(x0[[0, 1, 3]]))
    # the parameter's own range wins, and the box always holds the nominal
    lo, hi = search_bounds(np.array([-0.054, 3.0]), np.array([-0.15, 2.5]), np.array([0.05, 3.5]))
    np.testing.assert_allclose(lo, [-0.15, 2.5])
    np.testing.assert_allclose(hi, [-0.0135, 3.5])
    lo, hi = search_bounds(np.array([5.0]), np.array([6.0]), np.array([9.0]))   # nominal outside: kept
    assert lo[0] == 5.0 and hi[0] == 9.0
