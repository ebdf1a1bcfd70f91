"""Issue 6, "bad input": each case is a one-line error with exit status 2, never a traceback.

The command-line mains are called in process (``main(argv)``; argparse errors raise ``SystemExit(2)``) and a
few through a subprocess, to see what a user sees."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from proc_helpers import run_many

from autopilot.control.design.__main__ import main as design_main
from autopilot.hover_model import HoverModel, HoverModelError, shipped_path
from gcs_tools.cli import main as gcs_main
from gcs_tools.flightlog import FlightLogError, FlightRecord
from sitl import params as P
from sitl.analysis.__main__ import main as analysis_main
from sitl.demo import main as demo_main
from sitl.scenarios.__main__ import main as scenarios_main


def run_main(main, argv, capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, needle=""):
    assert rc == 2, (rc, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err and needle in err, (needle, err)


def _model_file(path, **change) -> str:
    d = json.loads(shipped_path("ingenuity").read_text())
    d.update(change)
    path.write_text(json.dumps(d))
    return str(path)


def test_non_utf8_model_file_to_gap_and_fit(tmp_path, capsys):
    bad = tmp_path / "latin1.json"
    bad.write_bytes(b'{"states": ["\xe9"]}')
    good = str(shipped_path("ingenuity"))
    for argv in (["gap", str(bad), good], ["gap", good, str(bad)], ["fit", str(bad)]):
        rc, _, err = run_main(analysis_main, argv, capsys)
        assert_one_line_error(rc, err, "not UTF-8")


def test_huge_matrices_to_gap(tmp_path, capsys):
    d = json.loads(shipped_path("ingenuity").read_text())
    F = np.array(d["F"])
    F[F != 0] = 1e300
    huge = _model_file(tmp_path / "huge.json", F=F.tolist())
    rc, _, err = run_main(analysis_main, ["gap", huge, str(shipped_path("ingenuity")), "--json"], capsys)
    assert_one_line_error(rc, err)


def test_gap_refuses_models_whose_names_differ(tmp_path, capsys):
    d = json.loads(shipped_path("ingenuity").read_text())
    swapped = _model_file(tmp_path / "swapped.json", states=["v", "u", *d["states"][2:]])
    rc, _, err = run_main(analysis_main, ["gap", str(shipped_path("ingenuity")), swapped], capsys)
    assert_one_line_error(rc, err, "differ in their states")
    renamed = _model_file(tmp_path / "inputs.json", inputs=["a", "b", "c", "d"])
    rc, _, err = run_main(analysis_main, ["gap", str(shipped_path("ingenuity")), renamed], capsys)
    assert_one_line_error(rc, err, "differ in their inputs")
    # the same file against itself: the names agree, the gap is zero
    rc, out, _ = run_main(analysis_main, ["gap", str(shipped_path("ingenuity")), str(shipped_path("ingenuity")),
                                          "--json"], capsys)
    assert rc == 0 and json.loads(out)["gap"] == pytest.approx(0.0, abs=1e-6)


def test_flap_couplings_with_no_steady_flapping(capsys):
    rc, _, err = run_main(analysis_main, ["trim", "--set", "flap_coupling_ab=1", "--set", "flap_coupling_ba=1"],
                          capsys)
    assert_one_line_error(rc, err, "flap_coupling_ab * flap_coupling_ba")
    # each value is in range on its own; the product decides (eigenvalues -1 +- sqrt(A_b B_a))
    P.load(sets=["flap_coupling_ab=1", "flap_coupling_ba=0.99"])
    with pytest.raises(P.ParamError):
        P.load(sets=["flap_coupling_ab=2", "flap_coupling_ba=0.5"])


@pytest.mark.parametrize("duration", ["-1", "0.01", "0.3", "nan", "1e9"])
def test_openloop_refuses_durations_it_cannot_measure(duration, capsys):
    rc, _, err = run_main(analysis_main, ["openloop", "--duration", duration, "--json"], capsys)
    assert_one_line_error(rc, err, "duration")


def test_openloop_shortest_measurable_duration_gives_finite_metrics(capsys):
    rc, out, err = run_main(analysis_main, ["openloop", "--duration", "0.35", "--json"], capsys)
    assert rc == 0 and "Warning" not in err
    m = json.loads(out)["metrics"]
    assert all(v is not None and np.isfinite(v) for ch in m.values() for v in ch.values())


def test_trim_failure_names_the_real_cause(capsys):
    rc, _, err = run_main(analysis_main, ["trim", "--density", "0.003"], capsys)
    assert_one_line_error(rc, err, "vertical force balance")
    assert "collective at its 18.0 deg maximum" in err
    # a trim that fails on roll moment with the cyclics locked blames the cyclic, not the collective limit
    rc, _, err = run_main(analysis_main, ["trim", "--set", "cyclic_max=0", "--set", "wind_east=20"], capsys)
    assert_one_line_error(rc, err, "roll moment balance")
    assert "lateral cyclic at its" in err


@pytest.mark.parametrize("seed", ["-1", "2e3", "x", str(2**63)])
def test_scenario_seed_must_be_usable(seed, capsys):
    rc, _, err = run_main(scenarios_main, ["run", "hover-steps", "--seed", seed, "--set", "turbulence_intensity=1"],
                          capsys)
    assert_one_line_error(rc, err, "--seed")


def test_margins_model_file_without_inertia(tmp_path, capsys):
    d = json.loads(shipped_path("ingenuity").read_text())
    del d["autopilot"]["inertia"]
    path = tmp_path / "noinertia.json"
    path.write_text(json.dumps(d))
    rc, _, err = run_main(design_main, ["margins", "--controller", "nonlinear", "--model", str(path)], capsys)
    assert_one_line_error(rc, err, "inertia")
    for bad in ({"autopilot": {"inertia": [1, 2]}}, {"autopilot": "x"}, {"M": [[0.0] * 9] * 9},
                {"F": [[1e308] * 9] * 9}):
        dd = json.loads(shipped_path("ingenuity").read_text())
        if "autopilot" in bad and isinstance(bad["autopilot"], dict):
            dd["autopilot"].update(bad["autopilot"])
        else:
            dd.update(bad)
        with pytest.raises(HoverModelError):
            HoverModel.from_dict(dd)


def test_demo_bad_vehicle_seed_and_params(tmp_path, capsys):
    for argv, needle in ((["--vehicle", "nosuch"], "unknown vehicle"), (["--seed", "-3"], "--seed"),
                         (["--scenario", "loop"], "unknown scenario"), (["--params", str(tmp_path / "no.json")],
                                                                      "cannot read parameter file")):
        rc, _, err = run_main(demo_main, [*argv, "--out", str(tmp_path / "demo")], capsys)
        assert_one_line_error(rc, err, needle)


def _record(n=20):
    t = np.linspace(0.0, 1.0, n)
    pos = np.column_stack([t, 0 * t, -3 + 0 * t])
    return dict(t=t, position=pos, reference=pos, yaw=0 * t, yaw_ref=0 * t, u=np.tile([0.16, 0, 0, 0], (n, 1)),
                saturated=np.zeros(n, bool), limits=np.array([-0.07, 0.31, 0.17]), gust=np.array([]),
                title=np.array("t"))


@pytest.mark.parametrize("change", [
    {"limits": np.array([0.1, 0.2])},                     # wrong limits length
    {"u": np.zeros((20, 2))},                             # 2-column u
    {"yaw": np.zeros(19)},
    {"t": np.zeros(20)},                                  # not increasing
    {"position": np.full((20, 3), np.nan)},
    {"gust": np.array([1.0, 2.0, 3.0])},
    {"u": np.array([["a"] * 4] * 20)},
])
def test_flight_log_with_wrong_shapes(tmp_path, capsys, change):
    data = dict(_record(), **change)
    path = tmp_path / "log.npz"
    np.savez(path, **data)
    with pytest.raises(FlightLogError):
        FlightRecord.load(path)
    rc, _, err = run_main(gcs_main, ["plot", str(path), "--out", str(tmp_path / "png")], capsys)
    assert_one_line_error(rc, err, str(path))


def test_what_a_user_sees_in_a_terminal(tmp_path):
    """Through real processes: one line on stderr, exit status 2."""
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\xff\xfe\x00")
    cmds = ([sys.executable, "-m", "sitl.analysis", "gap", str(bad), str(bad)],
            [sys.executable, "-m", "sitl.demo", "--vehicle", "nosuch", "--out", str(tmp_path)],
            [sys.executable, "-m", "sitl.analysis", "openloop", "--duration", "-1"])
    for p in run_many(list(cmds), timeout=120):       # side by side
        assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
        assert p.stderr.startswith("error:") and p.stdout == ""
