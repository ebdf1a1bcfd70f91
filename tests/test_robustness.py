"""Robustness of the nonlinear controller to plant parameter error (issue: density 0.0145-0.0185 kg/m^3,
+-20 % inertia).  The controller keeps the shipped nominal hover model; only the plant changes.

Why the sweep is meaningful (checked here from the trim, not assumed):

* In hover the rotors must carry the weight whatever the density, so C_T = T / (rho A V_tip^2) scales as
  1/rho and, by blade-element theory (theta_0 ~ 6 C_T/(sigma a) + 3/2 lambda, lambda ~ sqrt(C_T/2)), the
  trim collective rises as the density falls.  The controller's hover feed-forward is the nominal-density
  trim, so at the density extremes it is wrong by about a degree and the integrators must absorb it.
* The trim is a static force/moment balance, so it does not depend on the inertia at all: an inertia error
  acts only on the dynamics (the controller's tau_c = J_nominal alpha gives the wrong angular acceleration).

The sweep is the shipped grid campaigns (``campaigns/robustness-grid*.toml``, 27 cells: density x roll/pitch
inertia x yaw inertia) flown by ``bench/robustness.py`` through the campaign engine.  In CI: 6 of the 11
cells of the old fixed sweep (``CI_CELLS``), hover-steps and complex-gust, against the off-nominal targets
(``rb.TARGETS``: the thesis's nominal figures, over the whole envelope) -- one module fixture, 12 runs on 2
workers; the other 5 bench cells and the other 16 cells of each grid are ``slow``.  The CI cells are the
ones the figures hinge on (measured over the 11: settling and rms depend on the density, hardly on the
inertia): the thin-air cells, where the 2 % settling (6.70 s of 8 s) and the rms error (0.102 m of 0.15 m)
are worst; the dense-air, heavy cell, where the gust error is largest (0.242 m of 0.5 m); nominal; and the
light and heavy inertias at nominal density, which the yaw and tilt comparisons need.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest

from autopilot.hover_model import HoverModel
from sitl import params as P
from sitl.analysis.trim import trim_hover
from sitl.campaign import CampaignError, load_campaign

BENCH = Path(__file__).resolve().parents[1] / "bench" / "robustness.py"


def _load_bench():
    name = "bench_robustness"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses resolve annotations through sys.modules
    spec.loader.exec_module(mod)
    return mod


rb = _load_bench()

DENSITY_GRID = (0.0145, 0.0155, 0.0165, 0.0175, 0.0185)


@pytest.fixture(scope="module")
def trims():
    out = {}
    for rho in DENSITY_GRID:
        v, e = P.load(density=rho)
        out[rho] = (v, e, trim_hover(v, e))
    return out


# --------------------------------------------------------------------------- physics behind the sweep

def test_trim_collective_rises_monotonically_as_density_falls(trims):
    rhos = sorted(trims, reverse=True)  # falling density
    s0 = [float(trims[r][2].u[0]) for r in rhos]
    up = [float(trims[r][2].u[0] + trims[r][2].u[3]) for r in rhos]
    low = [float(trims[r][2].u[0] - trims[r][2].u[3]) for r in rhos]
    for series in (s0, up, low):
        assert all(b > a for a, b in zip(series, series[1:], strict=False)), series
    # across the design range the mean collective moves by more than a degree either side of nominal
    assert math.degrees(s0[-1] - s0[0]) > 1.5


def test_trim_thrust_carries_the_weight_so_ct_scales_as_inverse_density(trims):
    ct_rho, totals = [], []
    for rho, (v, _e, tr) in trims.items():
        s = tr.summary(v)
        assert tr.residual < 1e-6
        total = s["thrust_upper_N"] + s["thrust_lower_N"]
        # weight plus the small fuselage download (a fraction of a percent)
        assert s["weight_N"] <= total < 1.01 * s["weight_N"]
        totals.append(total)
        ct_rho.append((s["ct_upper"] + s["ct_lower"]) * rho)
    # the download ~ rho v_i^2 with v_i^2 ~ T/(2 rho A) does not depend on density either, so the trimmed
    # thrust is the same at every density and C_T * rho = T / (A V_tip^2) is constant
    assert max(totals) / min(totals) == pytest.approx(1.0, abs=1e-6)
    assert max(ct_rho) / min(ct_rho) == pytest.approx(1.0, abs=1e-6)


def test_trim_collective_stays_inside_range_at_lowest_density(trims):
    v, _e, tr = trims[min(trims)]
    up, low = tr.u[0] + tr.u[3], tr.u[0] - tr.u[3]
    # headroom for manoeuvring on both rotors: at least 5 deg to the top stop
    assert max(up, low) < v.collective_max - math.radians(5.0)


def test_controller_feedforward_is_the_nominal_trim_so_extremes_are_off_nominal(trims):
    model = HoverModel.load("ingenuity")
    nominal = trims[0.0165][2].u
    assert model.u_trim[0] == pytest.approx(float(nominal[0]), abs=math.radians(0.05))
    for rho in (0.0145, 0.0185):
        err = abs(float(trims[rho][2].u[0]) - float(model.u_trim[0]))
        assert math.degrees(err) > 0.5, (rho, math.degrees(err))


def test_trim_does_not_depend_on_inertia():
    base = trim_hover(*P.load(density=0.0145))
    for case in (rb.Case(0.0145, 0.8, 0.8), rb.Case(0.0145, 1.2, 0.8)):
        v, e = P.load(sets=case.sets())
        tr = trim_hover(v, e)
        assert tr.u == pytest.approx(base.u, abs=1e-9)
        assert (tr.roll, tr.pitch) == pytest.approx((base.roll, base.pitch), abs=1e-9)


# --------------------------------------------------------------------------- the sweep definition

def test_grid_files_are_the_same_27_cells_of_both_scenarios():
    camps = [load_campaign(f) for f in rb.GRID_FILES]
    assert [c.scenario for c in camps] == ["hover-steps", "complex-gust"]
    for c in camps:
        assert (c.sampling, c.runs, c.controller, c.feedback, c.vehicle) == (
            "grid", 27, "nonlinear", "truth", "ingenuity")
        cells = [rb.case_of(c, c.values(i)) for i in range(27)]
        assert cells == rb.grid_cases()  # density slowest, then roll/pitch, then yaw
    assert camps[0].canonical()["dispersions"] == camps[1].canonical()["dispersions"]


def test_case_sets_cover_the_issue_range():
    cases = rb.full_cases()
    assert len(cases) == 11 and len(set(cases)) == 11
    grid = {(c.density, c.scale_rp) for c in cases if c.scale_rp == c.scale_yaw}
    assert grid == {(d, s) for d in (0.0145, 0.0165, 0.0185) for s in (0.8, 1.0, 1.2)}
    mixed = {(c.scale_rp, c.scale_yaw) for c in cases if c.scale_rp != c.scale_yaw}
    assert mixed == {(1.2, 0.8), (0.8, 1.2)}
    quick = rb.quick_cases()
    assert len(quick) == 5 and set(quick) <= set(cases)
    assert rb.Case(0.0165, 1.0, 1.0) in quick
    camp = load_campaign(rb.GRID_FILES[1])
    bench, rest = rb.select(camp, "bench"), rb.select(camp, "rest")
    assert len(bench) == 11 and len(rest) == 16 and sorted(bench + rest) == list(range(27))
    assert {rb.case_of(camp, camp.values(i)) for i in bench} == set(cases)
    with pytest.raises(CampaignError, match="--cases must be one of"):
        rb.select(camp, "corners")


def test_grid_runs_fly_exactly_the_case_overrides():
    """The campaign's drawn values are the plant overrides the case names (so the plant is off-nominal)."""
    camp = load_campaign(rb.GRID_FILES[0])
    for i in range(camp.runs):
        v = camp.values(i)
        case = rb.case_of(camp, v)
        assert sorted(camp.sets(v)) == sorted(case.sets()), case


def test_case_sets_scale_the_plant_inertias():
    v0, e0 = P.preset("ingenuity")
    case = rb.Case(0.0185, 1.2, 0.8)
    v, e = P.load(sets=case.sets())
    assert e.air_density == 0.0185
    assert (v.inertia_xx, v.inertia_yy, v.inertia_zz) == pytest.approx(
        (1.2 * v0.inertia_xx, 1.2 * v0.inertia_yy, 0.8 * v0.inertia_zz), rel=1e-12)
    assert v.mass == v0.mass and e.gravity == e0.gravity


def test_targets_are_the_thesis_figures_and_fail_when_missed():
    hs, cg = rb.TARGETS["hover-steps"], rb.TARGETS["complex-gust"]
    assert (hs.max_overshoot_pct, hs.max_settling_s, hs.max_saturation, hs.max_final_m) == (15.0, 8.0, 0.0, 0.02)
    assert (cg.max_rms_m, cg.max_gust_m, cg.max_final_m, cg.landed) == (0.15, 0.5, 0.1, True)
    m = {"overshoot_pct.n": 1.0, "overshoot_pct.e": 2.0, "overshoot_pct.d": 0.0, "overshoot_pct.yaw": None,
         "settling_time_s.n": 7.9, "settling_time_s.e": 3.0, "settling_time_s.d": 2.0,
         "settling_time_s.yaw": 2.0, "final_error_m": 0.01, "saturation_fraction": 0.0}
    ok = {"stable": True, "error": None, "metrics": m}
    assert rb.target_failures(ok, "hover-steps") == []
    late = dict(ok, metrics=dict(m, **{"settling_time_s.n": 8.54}))  # issue 6: 8.54 s at a corner
    assert rb.target_failures(late, "hover-steps") == ["settling_time_s 8.54 (n) > 8.0 s"]
    never = dict(ok, metrics=dict(m, **{"settling_time_s.yaw": math.inf}))
    assert rb.target_failures(never, "hover-steps") == ["settling_time_s inf (yaw) > 8.0 s"]
    big = dict(ok, metrics=dict(m, **{"overshoot_pct.e": 15.5, "saturation_fraction": 0.01}))
    assert rb.target_failures(big, "hover-steps") == ["overshoot_pct 15.5 (e) > 15.0 %",
                                                      "saturation_fraction 0.01 > 0.0"]
    bad = {"stable": False, "error": "unstable: tilt 61 deg", "metrics": m}
    assert rb.target_failures(bad, "hover-steps") == ["unstable: tilt 61 deg"]
    g = {"rms_error_m": 0.1, "max_error_gust_m": 0.6, "final_error_m": 0.0, "landed": True}
    gust = {"stable": True, "error": None, "metrics": g}
    assert rb.target_failures(gust, "complex-gust") == ["max_error_gust_m 0.6 > 0.5"]
    assert rb.target_failures(dict(gust, metrics=dict(g, max_error_gust_m=0.2, landed=False)),
                              "complex-gust") == ["did not land"]
    assert rb.target_failures(dict(gust, metrics={}), "complex-gust") == [
        "rms_error_m None > 0.15", "max_error_gust_m None > 0.5", "final_error_m None > 0.1", "did not land"]


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert rb.main(["--workers", "0"]) == 2
    assert capsys.readouterr().err == "error: --workers must be >= 1, got 0\n"
    other = tmp_path / "hover.toml"
    other.write_text('scenario = "hover-steps"\nruns = 3\n[dispersions]\n'
                     'air_density = { dist = "uniform", low = 0.0145, high = 0.0185 }\n')
    assert rb.main([str(other), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "not the robustness grid" in err
    assert rb.main([str(tmp_path / "none.toml")]) == 2
    assert "cannot read the campaign file" in capsys.readouterr().err


# --------------------------------------------------------------------------- closed loop

def _check_against_targets(results, cells):
    assert [r["case"] for r in results] == sorted(cells, key=rb.grid_cases().index)
    for r in results:
        assert r["error"] is None and r["stable"], (r["case"].label, r["error"])
        assert r["target_failures"] == [], (r["scenario"], r["case"].label, r["target_failures"])


CI_CELLS = [rb.Case(0.0145, 0.8, 0.8), rb.Case(0.0145, 1.0, 1.0), rb.Case(0.0165, 0.8, 0.8),
            rb.Case(0.0165, 1.0, 1.0), rb.Case(0.0165, 1.2, 1.2), rb.Case(0.0185, 1.2, 1.2)]


def test_ci_cells_are_bench_cells_at_both_density_extremes():
    assert set(CI_CELLS) < set(rb.full_cases()) and len(set(CI_CELLS)) == 6
    assert {c.density for c in CI_CELLS} == {0.0145, 0.0165, 0.0185}
    assert {c.scale_rp for c in CI_CELLS} == {0.8, 1.0, 1.2}


@pytest.fixture(scope="module")
def sweep():
    """The CI cells of both grids, nonlinear controller, through the campaign engine (2 workers)."""
    return rb.sweep(which=CI_CELLS, workers=2)


@pytest.mark.parametrize("scenario", ["hover-steps", "complex-gust"])
def test_ci_cells_meet_the_off_nominal_targets(sweep, scenario):
    results = sweep[scenario]
    n_cells = len(CI_CELLS)
    assert len(results) == n_cells and {r["scenario"] for r in results} == {scenario}
    _check_against_targets(results, CI_CELLS)
    k, n, worst = rb.summary(results)
    assert k == n == n_cells and worst is not None


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover-steps", "complex-gust"])
def test_other_bench_cells_meet_the_off_nominal_targets(scenario):
    """The 5 cells of the old fixed sweep not flown in CI (the mixed inertia scales, ...)."""
    files = [f for f in rb.GRID_FILES if load_campaign(f).scenario == scenario]
    others = [c for c in rb.full_cases() if c not in set(CI_CELLS)]
    results = rb.sweep(files, which=others, workers=2)[scenario]
    assert len(results) == 5
    _check_against_targets(results, others)


def test_sweep_sees_the_density_and_inertia_errors(sweep):
    """Off-nominal is not free: at the thin end the feed-forward collective is a degree short and the heave
    integrator must take it up, so heave settles later than at nominal density; a larger inertia (the same
    torque, less angular acceleration: tau_c = J_nominal alpha) slows the yaw step (measured: 2.53 s at
    x0.8, 3.15 s with a 0.7 % overshoot at x1.2) and tilts the vehicle further in the moves."""
    by = {r["case"]: r["metrics"] for r in sweep["hover-steps"]}
    lo, nom = by[rb.Case(0.0145, 1.0, 1.0)], by[rb.Case(0.0165, 1.0, 1.0)]
    assert lo["settling_time_s.d"] > nom["settling_time_s.d"] + 1.0
    light, heavy = by[rb.Case(0.0165, 0.8, 0.8)], by[rb.Case(0.0165, 1.2, 1.2)]
    assert heavy["settling_time_s.yaw"] > light["settling_time_s.yaw"] + 0.3
    assert heavy["max_tilt_deg"] > light["max_tilt_deg"] + 0.3
    gust = {r["case"]: r["metrics"] for r in sweep["complex-gust"]}
    assert len({m["rms_error_m"] for m in gust.values()}) == len(CI_CELLS)  # every cell flies a different plant


def test_bench_cli_prints_the_sweep_lines(sweep, tmp_path, capsys, monkeypatch):
    """The bench's report, on the fixture's results (no second flight)."""
    monkeypatch.setattr(rb, "sweep", lambda *a, **k: sweep)
    assert rb.main(["--quiet"]) == 0
    out = capsys.readouterr().out.splitlines()
    n = 2 * len(CI_CELLS)
    assert out[-3:-1] == [f"robustness_stable {n}/{n}", f"robustness_targets {n}/{n}"]
    assert out[-1].startswith("robustness_worst_rms ") and "complex-gust" in out[-1]
    assert any(line.startswith("robustness_worst_settling_s ") for line in out)


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["hover-steps", "complex-gust"])
def test_rest_of_the_grid_meets_the_off_nominal_targets(scenario):
    """The 16 cells of each grid not in CI (mixed inertia scales at the density extremes, ...)."""
    files = [f for f in rb.GRID_FILES if load_campaign(f).scenario == scenario]
    results = rb.sweep(files, which="rest", workers=2)[scenario]
    rest = [c for c in rb.grid_cases() if c not in set(rb.full_cases())]
    _check_against_targets(results, rest)
