"""Monte Carlo campaigns (issue 9): the campaign file and its checks, the seeding rules, failures recorded,
resume, the table and the --json shape -- all on cheap runs.  The engines' bit-identity on real flights
is in tests/test_campaign_engines.py."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sitl import params as P
from sitl.campaign import CampaignError, load_campaign, parse_campaign, run_campaign, run_seed
from sitl.campaign.__main__ import main
from sitl.campaign.spec import DRAW_TAG
from sitl.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]

ISSUE_EXAMPLE = """\
scenario = "complex-gust"
controller = "nonlinear"
feedback = "truth"
vehicle = "ingenuity"
runs = 200
seed = 1
[dispersions]
air_density = { dist = "uniform", low = 0.0145, high = 0.0185 }
inertia_xx = { dist = "normal", mean = 0.0, std = 0.05, relative = true }
gust_speed = { dist = "truncnormal", mean = 10.0, std = 2.0, low = 5.0, high = 15.0 }
gust_direction = { dist = "choice", values = [0.0, 1.5708, 3.1416] }
"""

# cheap failures: slow servos diverge within about 4 s of flight; collective_min above collective_max
# makes the model raise (ParamError) before flying
FAILING = """\
scenario = "hover-steps"
runs = 4
seed = 5
[dispersions]
servo_rate_max = { dist = "choice", values = [0.1] }
collective_min = { dist = "choice", values = [0.0, 0.4] }
"""


def stored_code(out) -> str:
    """The code fingerprint a results directory was made with: resuming with it in these tests, so that an
    edit of the working tree between two calls (others at work in it) is no code mismatch."""
    return json.loads((Path(out) / "campaign.json").read_text())["code"]


def write(tmp_path, text, name="c.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


# --------------------------------------------------------------------------- the file and its checks

def test_issue_example_parses_with_nominals_from_preset_and_scenario():
    c = parse_campaign(ISSUE_EXAMPLE)
    assert (c.scenario, c.controller, c.feedback, c.vehicle, c.runs, c.seed) == (
        "complex-gust", "nonlinear", "truth", "ingenuity", 200, 1)
    assert c.names == ["air_density", "inertia_xx", "gust_speed", "gust_direction"]
    nominal = dict(c.nominal)
    assert nominal["inertia_xx"] == P.VehicleParams().inertia_xx
    assert nominal["gust_speed"] == 10.0  # the scenario's gust, not the preset's 0


@pytest.mark.parametrize("edit, line, fragment", [
    (("runs = 200", "runz = 200"), 5, "runz: unknown key"),
    (("air_density =", "air_densty ="), 8, "did you mean air_density"),
    (('dist = "uniform"', 'dist = "lognorm"'), 8, "unknown distribution 'lognorm'"),
    (("high = 0.0185 }", "high = 0.0185, width = 2 }"), 8, "dispersions.air_density.width: unknown key"),
    (("low = 0.0145", "low = 0.0001"), 8, "outside the range of air_density [0.001, 1.5]"),
    (("std = 0.05", "std = 0.5"), 9, "use truncnormal"),
    (("3.1416]", "3.1416, 7.0]"), 11, "value 7 rad is outside the range of gust_direction"),
    (("low = 5.0", "low = 16.0"), 10, "low (16) must be below high (15)"),
    (("seed = 1", "seed = 1 2"), 6, "malformed TOML"),
    (("seed = 1", "seed = -1"), 6, "seed: expected an integer"),
    (('"nonlinear"', '"pid"'), 2, "'pid' is not one of"),
    (('"complex-gust"', '"hover"'), 1, "'hover' is not one of"),
    (("relative = true", "relative = 1"), 9, "expected true or false"),
    (("runs = 200", "runs = 0"), 5, "expected an integer in [1, 1000000], got 0"),
    (("runs = 200", "runs = 2000000"), 5, "expected an integer in [1, 1000000], got 2000000"),
    (("runs = 200", "runs = 2.5"), 5, "expected an integer in [1, 1000000], got 2.5"),
    (("[dispersions]", "[dispersion]"), 7, "dispersion: unknown key"),
    (("inertia_xx = { dist", "inertia_xx = { dist = 3, dst"), 9, "unknown distribution 3"),
])
def test_bad_campaign_is_one_line_naming_line_and_key_exit_2(tmp_path, capsys, edit, line, fragment):
    path = write(tmp_path, ISSUE_EXAMPLE.replace(*edit))
    assert main([path, "--out", str(tmp_path / "out"), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"error: {path}:{line}: ") and fragment in err, err
    assert not (tmp_path / "out").exists()  # nothing written for a bad file


def test_more_checks(tmp_path):
    base = 'scenario = "hover-steps"\nruns = 2\n'
    bad = {
        '[dispersions]\nmass = { dist = "uniform", low = 0.1, high = 0.2 }\n[set]\nmass = 1.0\n': "both fixed",
        '[set]\nmass = 99.0\n': "outside the range of mass",
        '[set]\nimu_gyro_noise = 0.1\n': "unknown parameter",  # sensor parameters: once params lists them
        '[dispersions]\nmass = { same_as = "inertia_xx" }\n': "not a dispersed parameter",
        '[dispersions]\nmass = 3.0\n': "expected an inline table",
        '[dispersions]\nmass = { low = 1.0, high = 2.0 }\n': "dist: missing",
        '[dispersions]\nmass = { dist = "normal", mean = 1.0 }\n': "std: missing for normal",
        '[dispersions]\nmass = { dist = "choice", values = [] }\n': "non-empty list",
        '[dispersions]\nmass = { dist = "choice", values = ["a"] }\n': "expected a number",
        '[dispersions]\nwind_east = { dist = "uniform", low = -0.1, high = 0.1, relative = true }\n':
            "nominal wind_east is 0",
        'sampling = "grid"\n[dispersions]\nmass = { dist = "uniform", low = 1.0, high = 2.0 }\n':
            "grid\" needs choice",
        '[set]\ncollective_min = 0.4\n': "collective_min",
    }
    for text, fragment in bad.items():
        with pytest.raises(CampaignError, match=None) as ei:
            parse_campaign(base + text, "f.toml")
        assert fragment in str(ei.value) and "\n" not in str(ei.value), (text, str(ei.value))
    # a key in a [dispersions.NAME] table is found on its own line
    with pytest.raises(CampaignError) as ei:
        parse_campaign(base + '[dispersions.mass]\ndist = "uniform"\nlow = 1.0\nhigh = 2.0\nrelativ = true\n', "f")
    assert str(ei.value).startswith("f:7: dispersions.mass.relativ: unknown key")
    with pytest.raises(CampaignError, match="runs: missing"):
        parse_campaign('scenario = "hover-steps"\n')
    with pytest.raises(CampaignError, match="cannot read"):
        load_campaign(tmp_path / "missing.toml")


def test_ekf_feedback_is_passed_only_when_run_scenario_takes_it():
    import inspect

    from sitl.scenarios.run import run_scenario

    text = ISSUE_EXAMPLE.replace('feedback = "truth"', 'feedback = "ekf"')
    if "feedback" in inspect.signature(run_scenario).parameters:
        assert parse_campaign(text).feedback == "ekf"
    else:
        with pytest.raises(CampaignError, match="needs run_scenario"):
            parse_campaign(text)
    with pytest.raises(CampaignError, match="'radar' is not one of truth, ekf"):
        parse_campaign(text.replace('"ekf"', '"radar"'))


# --------------------------------------------------------------------------- seeds and draws

def test_run_seeds_are_seedsequence_spawns_independent_of_the_run_count():
    kids = np.random.SeedSequence(1).spawn(50)
    seeds = [run_seed(1, i) for i in range(50)]
    assert seeds == [int(k.generate_state(1, np.uint32)[0]) for k in kids]
    assert len(set(seeds)) == 50
    a = parse_campaign(ISSUE_EXAMPLE)
    b = parse_campaign(ISSUE_EXAMPLE.replace("runs = 200", "runs = 7"))
    assert [a.values(i) for i in range(7)] == [b.values(i) for i in range(7)]
    assert a.fingerprint() == b.fingerprint()  # so a campaign can be extended and resumed
    assert parse_campaign(ISSUE_EXAMPLE.replace("seed = 1", "seed = 2")).values(0) != a.values(0)


def test_values_come_from_the_run_seed_alone_per_parameter_stream():
    a = parse_campaign(ISSUE_EXAMPLE)
    lines = ISSUE_EXAMPLE.splitlines()
    reordered = "\n".join(lines[:7] + lines[7:][::-1]) + "\n"
    fewer = ISSUE_EXAMPLE.replace('inertia_xx = { dist = "normal", mean = 0.0, std = 0.05, relative = true }\n', "")
    b, c = parse_campaign(reordered), parse_campaign(fewer)
    for i in range(20):
        va = a.values(i)
        assert b.values(i) == va
        assert {k: v for k, v in va.items() if k != "inertia_xx"} == c.values(i)
        # the air density draw, recomputed from the run's seed by hand
        s = a.run_seed(i)
        rng = np.random.default_rng(np.random.SeedSequence([s, DRAW_TAG, __import__("zlib").crc32(b"air_density")]))
        assert va["air_density"] == rng.uniform(0.0145, 0.0185)
        # and not the same stream as the simulation's default_rng(seed) (turbulence)
        assert va["air_density"] != np.random.default_rng(s).uniform(0.0145, 0.0185)


def test_distributions_respect_their_laws():
    c = parse_campaign(ISSUE_EXAMPLE.replace("runs = 200", "runs = 3000"))
    v = [c.values(i) for i in range(3000)]
    rho = np.array([x["air_density"] for x in v])
    ixx = np.array([x["inertia_xx"] for x in v]) / 0.035 - 1.0
    gs = np.array([x["gust_speed"] for x in v])
    gd = np.array([x["gust_direction"] for x in v])
    assert 0.0145 <= rho.min() and rho.max() <= 0.0185 and abs(rho.mean() - 0.0165) < 1e-4
    assert abs(ixx.mean()) < 0.005 and abs(ixx.std() - 0.05) < 0.004
    assert 5.0 <= gs.min() and gs.max() <= 15.0 and abs(gs.mean() - 10.0) < 0.15 and gs.std() < 2.0
    assert set(gd) == {0.0, 1.5708, 3.1416} and min(np.mean(gd == x) for x in set(gd)) > 0.28


def test_grid_enumerates_every_combination_once_and_ties_share_the_draw():
    c = load_campaign(ROOT / "campaigns" / "robustness-grid.toml")
    assert c.sampling == "grid" and c.runs == 27 and c.scenario == "complex-gust"
    combos = {(v["air_density"], round(v["inertia_xx"] / 0.035, 9), round(v["inertia_zz"] / 0.045, 9))
              for v in (c.values(i) for i in range(27))}
    assert len(combos) == 27
    for i in range(27):
        v = c.values(i)
        assert v["inertia_yy"] == v["inertia_xx"]
    # the 11 cases of bench/robustness.py are all in it, with the very values it flies
    vp = P.VehicleParams()
    cases = [(d, s, s) for d in (0.0145, 0.0165, 0.0185) for s in (0.8, 1.0, 1.2)] + [
        (0.0165, 1.2, 0.8), (0.0165, 0.8, 1.2)]
    flown = [c.values(i) for i in range(27)]
    for d, s_rp, s_yaw in cases:
        want = {"air_density": d, "inertia_xx": vp.inertia_xx * s_rp, "inertia_yy": vp.inertia_yy * s_rp,
                "inertia_zz": vp.inertia_zz * s_yaw}
        assert want in flown, want
    assert c.values(0)["air_density"] == 0.0145 and c.values(26)["air_density"] == 0.0185  # slowest first


def test_shipped_monte_carlo_campaign_is_the_issue_figure():
    c = load_campaign(ROOT / "campaigns" / "complex-gust-robustness.toml")
    assert c.runs >= 200 and c.scenario == "complex-gust" and c.controller == "nonlinear"
    assert set(c.names) >= {"air_density", "inertia_xx", "inertia_yy", "inertia_zz", "mass", "gust_speed",
                            "gust_direction"}
    v = [c.values(i) for i in range(c.runs)]
    ratio = np.array([[x[k] / d for k, d in (("inertia_xx", 0.035), ("inertia_zz", 0.045), ("mass", 1.8))]
                      for x in v])
    assert ratio[:, :2].min() >= 0.8 - 1e-12 and ratio[:, :2].max() <= 1.2 + 1e-12
    assert ratio[:, :2].min() < 0.82 and ratio[:, :2].max() > 1.18  # the +-20 % is really explored
    assert 0.95 - 1e-12 <= ratio[:, 2].min() and ratio[:, 2].max() <= 1.05 + 1e-12
    load_campaign(ROOT / "campaigns" / "hover-steps-40.toml")


# --------------------------------------------------------------------------- failures, resume, outputs

@pytest.fixture(scope="module")
def failing(tmp_path_factory):
    d = tmp_path_factory.mktemp("failing")
    path = write(d, FAILING)
    out = d / "out"
    return path, out, run_campaign(load_campaign(path), out, workers=2, progress=False, plots=True)


def test_failed_runs_are_recorded_with_reason_seed_values_and_never_stop_the_campaign(failing):
    path, out, res = failing
    assert res["failures"] == 4 and len(res["runs"]) == 4 and res["resumed"] == 0
    camp = load_campaign(path)
    for r in res["runs"]:
        assert r["seed"] == camp.run_seed(r["index"]) and r["values"] == camp.values(r["index"])
        assert r["stable"] is False
        if r["values"]["collective_min"] == 0.4:  # the model raised: its exception is the reason
            assert r["error"].startswith("ParamError: collective_min") and r["metrics"] == {}
        else:  # flew and diverged: the reason, and the metrics of the flight until then
            assert r["error"].startswith("unstable: tilt") and r["metrics"]["sim_time_s"] < 42.0
    assert {r["values"]["collective_min"] for r in res["runs"]} == {0.0, 0.4}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failure_rate"] == 1.0 and len(summary["failed_runs"]) == 4
    assert (out / "trajectories.png").exists()


def test_results_csv_has_a_row_per_run_with_values_metrics_stable_error(failing):
    _, out, res = failing
    with open(out / "results.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["index"]) for r in rows] == [0, 1, 2, 3]
    head = list(rows[0])
    assert head[:4] == ["index", "seed", "servo_rate_max", "collective_min"]
    assert {"stable", "error", "rms_error_m", "settling_time_s.n", "max_tilt_deg"} <= set(head)
    for row, r in zip(rows, res["runs"], strict=True):
        assert int(row["seed"]) == r["seed"] and float(row["collective_min"]) == r["values"]["collective_min"]
        assert row["stable"] == "False" and row["error"] == r["error"]
        if r["metrics"]:
            assert float(row["rms_error_m"]) == r["metrics"]["rms_error_m"]  # repr: exact
            assert float(row["settling_time_s.n"]) == r["metrics"]["settling_time_s.n"]  # 'inf' parses
        else:
            assert row["rms_error_m"] == ""


def test_results_csv_reads_as_is_in_pandas_when_installed(failing):
    """pandas is not a dependency (the csv-module test above is the one that always runs); where it is
    installed, read_csv with no options gives numeric columns, inf as a float and booleans as bool."""
    pd = pytest.importorskip("pandas")
    _, out, res = failing
    df = pd.read_csv(out / "results.csv")
    assert list(df["index"]) == [0, 1, 2, 3] and df["seed"].dtype.kind == "i"
    assert df["stable"].dtype == bool and df["collective_min"].dtype.kind == "f"
    assert df["settling_time_s.n"].dtype.kind == "f"


def test_resume_skips_finished_runs_and_reflies_missing_ones(failing, tmp_path):
    path, out, res = failing
    import shutil

    d = tmp_path / "copy"
    shutil.copytree(out, d)
    (d / "runs" / "0002.json").unlink()
    eng = json.loads((d / "runs" / "0001.json").read_text())
    eng["engine_failure"] = True  # a worker that died: flown again on resume
    (d / "runs" / "0001.json").write_text(json.dumps(eng))
    again = run_campaign(load_campaign(path), d, workers=1, progress=False, plots=False, code=stored_code(d))
    assert again["resumed"] == 2
    assert again["runs"] == res["runs"]  # the re-flown runs give the same records
    # another campaign in the same directory is refused
    other = write(tmp_path, FAILING.replace("seed = 5", "seed = 6"), "other.toml")
    with pytest.raises(CampaignError, match="different campaign"):
        run_campaign(load_campaign(other), d, workers=1, progress=False)


def test_interrupted_campaign_keeps_every_finished_run_and_resumes(tmp_path):
    """SIGINT (Ctrl-C) mid-campaign: the run in flight finishes and is kept, exit 130 with one line after
    the notice, the finished runs on disk with the table, and the same command resumes from them.  On a
    stand-in job (a 1 s sleep: the engine's behaviour does not depend on what a run computes), which logs
    each start."""
    import os
    import signal
    import time

    text = ('scenario = "hover-steps"\nruns = 4\nseed = 3\n[dispersions]\n'
            'air_density = { dist = "uniform", low = 0.0145, high = 0.0185 }\n')
    path, out, log = write(tmp_path, text), tmp_path / "out", tmp_path / "starts.log"
    p = subprocess.Popen([sys.executable, "-m", "sitl.campaign", path, "--workers", "1", "--out", str(out),
                          "--no-plots", "--job", "sitl.campaign.standin:nap"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "MARS_STANDIN_SLEEP_S": "1.0", "MARS_STANDIN_LOG": str(log)})
    try:
        t0 = time.monotonic()
        while not (out / "runs" / "0000.json").exists():
            assert p.poll() is None and time.monotonic() - t0 < 120, "no run finished"
            time.sleep(0.05)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("campaign [")]
    assert lines[0] == "interrupt: finishing the runs in flight (Ctrl-C again to abandon them)", err
    assert len(lines) == 2 and lines[1].startswith("interrupted: ") and "resume" in lines[1], err
    done = sorted(int(f.stem) for f in (out / "runs").glob("*.json"))
    # every run that started finished and was kept (the one in flight at the Ctrl-C included); none after
    assert sorted(int(x) for x in log.read_text().split()) == done
    assert 2 <= len(done) < 4 and done == list(range(len(done)))  # one worker: in index order
    with open(out / "results.csv", newline="") as fh:
        assert [int(r["index"]) for r in csv.DictReader(fh)] == done
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["not_run"] == 4 - len(done)
    again = run_campaign(load_campaign(path), out, workers=1, progress=False, plots=False, indices=done,
                         code=stored_code(out))
    assert again["resumed"] == len(done) and [r["index"] for r in again["runs"]] == done
    assert all(r["stable"] and r["error"] is None for r in again["runs"])
    with pytest.raises(CampaignError, match="run index 4 is outside"):
        run_campaign(load_campaign(path), out, workers=1, progress=False, indices=[4])


def test_cli_json_shape_quiet_stderr_and_strict(failing, capsys, monkeypatch):
    path, out, _ = failing
    code = stored_code(out)
    monkeypatch.setattr("sitl.campaign.run.fingerprint_of", lambda root: code)
    assert main([path, "--out", str(out), "--json", "--no-plots"]) == 0
    cap = capsys.readouterr()
    assert cap.err == ""  # no progress bar with --json
    d = json.loads(cap.out)
    assert set(d) == {"runs", "summary", "failures", "resumed", "wall_time_s"}
    assert d["resumed"] == 4 and d["failures"] == 4
    for r in d["runs"]:
        assert set(r) == {"index", "seed", "values", "metrics", "stable", "error"}
    for stats in d["summary"].values():
        assert set(stats) == {"p50", "p95", "max"}
    assert cli_main(["campaign", path, "--out", str(out), "--strict", "--no-plots"]) == 1
    cap = capsys.readouterr()
    assert "4 failed" in cap.out and "failed run 0" in cap.out
    assert "campaign [" in cap.err  # the progress line


def test_python_m_entry_point_exits_2_on_bad_flags(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.campaign", write(tmp_path, FAILING), "--workers", "0"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.strip() == "error: --workers must be >= 1, got 0"
    p = subprocess.run([sys.executable, "-m", "sitl.campaign", write(tmp_path, "runs = [\n")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stderr.count("\n") == 1 and "malformed TOML" in p.stderr


def test_summary_percentiles_over_successful_runs():
    from sitl.campaign.results import summarize

    recs = [{"stable": True, "error": None, "metrics": {"a": float(i), "s": math.inf if i > 97 else 1.0}}
            for i in range(100)] + [{"stable": False, "error": "unstable: x", "metrics": {"a": 1e6}}]
    s = summarize(recs)
    assert s["a"] == {"p50": 49.5, "p95": float(np.percentile(np.arange(100.0), 95)), "max": 99.0}
    assert s["s"]["p50"] == 1.0 and s["s"]["max"] == math.inf


def test_dask_scheduler_address_gives_the_local_pool_records(failing, tmp_path):
    import logging

    from distributed import LocalCluster

    path, _, res = failing
    with LocalCluster(n_workers=1, processes=True, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        got = run_campaign(load_campaign(path), tmp_path / "d", scheduler=cluster.scheduler_address,
                           progress=False, plots=False)
    assert json.dumps(got["runs"]) == json.dumps(res["runs"])


def test_unreachable_scheduler_is_a_one_line_error(tmp_path, capsys):
    assert main([write(tmp_path, FAILING), "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: cannot connect to the Dask scheduler tcp://127.0.0.1:9") and err.count("\n") == 1
