"""The thesis scenarios flown in process: the figures the issue sets, determinism, bad input."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from proc_helpers import run_many

from autopilot.control.registry import make_controller
from autopilot.hover_model import HoverModel
from sitl import params
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant
from sitl.runner import InProcessRunner
from sitl.scenarios import NAMES, build
from sitl.scenarios.run import ScenarioError, run_scenario

RESULT_KEYS = {"scenario", "controller", "stable", "rms_error_m", "max_error_m", "max_error_gust_m",
               "final_error_m", "overshoot_pct", "settling_time_s", "saturation_fraction", "sim_time_s",
               "wall_time_s"}


@pytest.fixture(scope="module")
def results():
    cache = {}

    def get(name, controller):
        if (name, controller) not in cache:
            cache[(name, controller)] = run_scenario(name, controller)
        return cache[(name, controller)]

    return get


@pytest.mark.parametrize("controller", ["baseline", "nonlinear"])
def test_hover_steps_meet_the_figures(results, controller):
    r = results("hover-steps", controller)
    assert RESULT_KEYS <= set(r)
    assert r["stable"], r["reason"]
    for axis in ("n", "e", "d", "yaw"):
        assert r["overshoot_pct"][axis] <= 15.0, (axis, r["overshoot_pct"])
        assert r["settling_time_s"][axis] <= 8.0, (axis, r["settling_time_s"])
    assert r["saturation_fraction"] == 0.0 and r["warnings"] == []
    assert r["final_error_m"] < 0.02
    log = r["_log"]
    # each step reached: position within 2 cm of the new setpoint just before the next step
    for t, k, target in ((11.9, 0, 1.0), (21.9, 1, 1.0), (31.9, 2, -4.0)):
        assert abs(log.state[int(t * 500), k] - target) < 0.02


def test_large_steps_nonlinear_holds_and_baseline_degradation_is_quantified(results):
    nl, bl = results("large-steps", "nonlinear"), results("large-steps", "baseline")
    assert nl["stable"], nl["reason"]
    for axis in ("n", "e", "d"):
        assert nl["overshoot_pct"][axis] <= 10.0
    # the degradation of the baseline is reported, not hidden: it saturates and couples axes more
    assert bl["stable"]
    assert bl["saturation_fraction"] > nl["saturation_fraction"]
    assert bl["cross_coupling_m"]["n"] > nl["cross_coupling_m"]["n"]
    assert bl["max_tilt_deg"] > 10.0


def test_complex_gust_nonlinear_figures_and_better_than_baseline(results):
    nl, bl = results("complex-gust", "nonlinear"), results("complex-gust", "baseline")
    assert nl["stable"] and bl["stable"]
    assert nl["rms_error_m"] <= 0.15
    assert nl["max_error_gust_m"] <= 0.5
    assert nl["final_error_m"] <= 0.1
    assert nl["rms_error_m"] < bl["rms_error_m"]
    assert nl["max_error_gust_m"] < bl["max_error_gust_m"]
    assert nl["landed"] and bl["landed"] and nl["warnings"] == [] == bl["warnings"]
    log = nl["_log"]
    # the gust really blew: 10 m/s toward north between 42 and 45 s, nothing outside
    w = log.wind[:, 0]
    t = log.t
    assert np.allclose(w[(t > 42.1) & (t < 44.9)], 10.0) and np.allclose(w[t < 41.9], 0.0)
    assert np.allclose(w[t > 45.1], 0.0)
    # it took off, reached 3 m and came back down onto the ground where it started
    assert log.state[:, 2].min() < -2.9
    assert abs(log.state[-1, 2] - Plant(*params.load()).resting_state()[2]) < 0.02


def test_determinism_same_seed_same_flight_with_turbulence():
    v, e = params.load(sets=["turbulence_intensity=1.0", "wind_east=3"])
    model = HoverModel.load("ingenuity")
    tr = trim_hover(v, e)
    ref = build("hover-steps", -0.2).trajectory

    def fly(seed):
        r = InProcessRunner.with_controller(v, e, make_controller("nonlinear", model), ref, seed=seed)
        return r.run(Plant(v, e).hover_state(3.0, tr), 4.0)

    a, b, c = fly(7), fly(7), fly(8)
    assert np.array_equal(a.state, b.state) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.state, c.state)
    assert a.stable and np.max(np.abs(a.wind[:, 0])) > 0.1


def test_robust_to_plant_parameters_it_was_not_tuned_for():
    r = run_scenario("hover-steps", "nonlinear", sets=["air_density=0.0145", "inertia_xx=0.042",
                                                       "inertia_yy=0.042", "inertia_zz=0.054"])
    assert r["stable"] and max(r["overshoot_pct"][a] for a in "ned") <= 15.0


def test_unstable_gains_give_stable_false_with_reason():
    r = run_scenario("hover-steps", "nonlinear", gain_sets=["rate_rp.kp=2000"])
    assert r["stable"] is False and "limit cycle" in r["reason"]
    assert r["sim_time_s"] < 42.0
    for k in ("rms_error_m", "max_error_m", "final_error_m"):
        assert math.isfinite(r[k])


def test_too_thin_air_is_reported_not_hidden():
    r = run_scenario("complex-gust", "nonlinear", sets=["air_density=0.006"])
    assert not r["landed"]
    assert any("never left the ground" in w for w in r["warnings"])
    assert any("control authority" in w for w in r["warnings"])


def test_bad_input():
    with pytest.raises(ScenarioError):
        run_scenario("loop-the-loop", "nonlinear")
    py = [sys.executable, "-m", "sitl.scenarios"]
    bad = ((["run", "nope"], "unknown scenario"),
           (["run", "hover-steps", "--controller", "lqr"], "unknown controller"),
           (["run", "hover-steps", "--set", "flux=1"], "unknown parameter"),
           (["run", "hover-steps", "--set", "air_density=9"], "outside its range"),
           (["run", "hover-steps", "--gain", "rate_rp.nope=1"], "unknown field"),
           (["run", "hover-steps", "--vehicle", "zeppelin"], "vehicle"))
    p, *refused = run_many([[*py, "list"], *([*py, *args, "--json"] for args, _ in bad)], timeout=120)
    assert p.returncode == 0 and all(n in p.stdout for n in NAMES)
    for (args, needle), p in zip(bad, refused, strict=True):
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr, (args, p.stderr)


@pytest.mark.slow
def test_cli_run_writes_plots_and_json(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sitl.scenarios", "run", "hover-steps", "--controller", "baseline",
                        "--seed", "3", "--plot", str(tmp_path), "--json"], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert RESULT_KEYS <= set(d) and d["seed"] == 3
    assert len(d["plots"]) == 3 and all((tmp_path / f.split("/")[-1]).exists() for f in d["plots"])


def test_same_seed_same_flight_across_processes():
    args = [sys.executable, "-m", "sitl.scenarios", "run", "hover-steps", "--controller", "baseline", "--seed", "11",
            "--set", "turbulence_intensity=0.8", "--set", "wind_north=2", "--json"]
    procs = run_many([args, args, [*args[:8], "12", *args[9:]]], timeout=600)     # three processes, side by side
    for p in procs:
        assert p.returncode == 0, p.stderr
    *outs, other = (json.loads(p.stdout) for p in procs)
    for k in ("rms_error_m", "max_error_m", "final_error_m", "overshoot_pct", "settling_time_s"):
        assert outs[0][k] == outs[1][k], k
    assert other["rms_error_m"] != outs[0]["rms_error_m"]
