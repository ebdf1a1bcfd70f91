"""Tuning and robustness analysis: the margins the issue asks for, on the design model and with flapping."""

import json
import sys

import control
import numpy as np
import pytest
from proc_helpers import run_many

from autopilot.control.design import tuning as T
from autopilot.control.design.analysis import loop_report, margins_report
from autopilot.control.design.loops import closed_loop_poles
from autopilot.control.gains import override_gains
from autopilot.control.tuning_defaults import baseline_gains, nonlinear_gains
from autopilot.hover_model import HoverModel

LOOPS = ("heave", "yaw", "roll", "pitch", "north", "east")


def _flapping_file(tmp_path_factory):
    from sitl import params
    from sitl.analysis.linearize import linearize

    v, e = params.load("ingenuity")
    path = tmp_path_factory.mktemp("flap") / "flap.json"
    linearize(v, e, flapping=True).save(path)
    return path


@pytest.fixture(scope="module")
def flapping_file(tmp_path_factory):
    """The plant's 13-state (flapping) linearisation, fresh, as a model file."""
    return _flapping_file(tmp_path_factory)


@pytest.fixture(scope="module")
def flapping(flapping_file):
    return HoverModel.load("ingenuity", flapping_file)


MARGINS = [sys.executable, "-m", "autopilot.control.design", "margins"]


@pytest.fixture(scope="module")
def margins_runs(flapping_file, tmp_path_factory):
    """``python -m autopilot.control.design margins --controller C [--model FLAP] --json`` for both controllers,
    on the design model and on the fresh 13-state linearisation (the baseline on the design model with
    ``--plot``), and a run with an unknown controller: run once, side by side (a report costs seconds, the
    multiloop disk margin), read by the requirements test, the CLI test and the phase-margin test."""
    plots = tmp_path_factory.mktemp("nichols")
    cases = [(c, f) for c in ("baseline", "nonlinear") for f in (False, True)]
    cmds = [[*MARGINS, "--controller", c, "--json", *(["--model", str(flapping_file)] if f else []),
             *(["--plot", str(plots)] if (c, f) == ("baseline", False) else [])] for c, f in cases]
    runs = run_many([*cmds, [*MARGINS, "--controller", "lqr"]], timeout=600)
    return dict(zip(cases, runs, strict=False)), runs[-1], plots


@pytest.fixture(scope="module")
def reports(margins_runs):
    """{(controller, with_flapping): margins report}: the JSON of the CLI runs."""
    out = {}
    for key, p in margins_runs[0].items():
        assert p.returncode == 0, (key, p.stderr)
        out[key] = json.loads(p.stdout)
    return out


@pytest.mark.parametrize("controller", ["baseline", "nonlinear"])
@pytest.mark.parametrize("with_flapping", [False, True])
def test_margins_meet_requirements(controller, with_flapping, reports):
    rep = reports[controller, with_flapping]
    assert rep["closed_loop_stable"]
    for loop in LOOPS:
        r = rep["loops"][loop]
        assert r["closed_loop_stable"], loop
        assert r["gain_margin_db"] >= 6.0, (loop, r)
        assert r["phase_margin_deg"] >= 35.0, (loop, r)
        assert r["disk_gain_margin_db"] <= r["gain_margin_db"] + 1e-6
    assert rep["multiloop"]["disk_gain_margin_db"] >= 4.0
    assert rep["multiloop"]["disk_phase_margin_deg"] >= 25.0
    # crossovers land where the tuning put them (decoupled design on the 13-state design model vs the
    # coupled analysis on the same model: the plant, which the 13-state model matches)
    if with_flapping:
        if controller == "baseline":
            assert rep["loops"]["roll"]["crossover_rad_s"] == pytest.approx(7.0, rel=0.1)
            assert rep["loops"]["heave"]["crossover_rad_s"] == pytest.approx(2.5, rel=0.05)
            assert rep["loops"]["north"]["crossover_rad_s"] == pytest.approx(1.2, rel=0.1)
        else:
            assert rep["loops"]["roll"]["crossover_rad_s"] == pytest.approx(12.0, rel=0.1)


def _loop_at(G, pid, wc):
    """Open-loop L(j wc) of a PI/PID (derivative on the measurement, filtered) on the channel G."""
    s = 1j * wc
    c = pid.kp + pid.ki / s + (pid.kd * s / (pid.tau_d * s + 1.0) if pid.kd else 0.0)
    return c * complex(np.squeeze(G(s)))


def test_tuned_loops_meet_their_spec_on_the_design_channel():
    """Every tuned loop has |L| = 1 at its crossover and the phase margin its spec asks for, on the channel
    of the 13-state design model (with servo lag and delay) it was shaped on."""
    m, d = HoverModel.load(), HoverModel.load(flapping=True)
    act = T.actuator_tf(m)
    s = control.tf("s")
    nl, bl = nonlinear_gains(), baseline_gains()
    checks = [(act * T.rate_channel(m, d, "p"), nl.rate_rp, T.NONLINEAR_SPEC["rate_rp"]),
              (act * T.rate_channel(m, d, "r"), nl.rate_yaw, T.NONLINEAR_SPEC["rate_yaw"]),
              (act / (s - d.A[d.idx("w"), d.idx("w")]), nl.vel_vertical, T.NONLINEAR_SPEC["vel_vertical"]),
              (act * T.rate_channel(m, d, "p") / s, bl.roll, T.BASELINE_SPEC["roll"]),
              (act * T.rate_channel(m, d, "r") / s, bl.yaw, T.BASELINE_SPEC["yaw"])]
    for G, pid, spec in checks:
        L = _loop_at(G, pid, spec[0])
        assert abs(L) == pytest.approx(1.0, abs=1e-6)
        assert 180.0 + np.degrees(np.angle(L)) == pytest.approx(spec[1], abs=1e-4)
    # on the 9-state model the channel is exactly the textbook 1 / (s - L_p) (the allocation inverts it)
    G9 = T.rate_channel(m, m, "p")
    for w in (1.0, 12.0, 60.0):
        assert complex(np.squeeze(G9(1j * w))) == pytest.approx(1.0 / (1j * w - m.A[m.idx("p"), m.idx("p")]),
                                                                  rel=1e-9)


def test_the_design_model_sets_the_rate_gain():
    """Tuned on the 9-state model the rate PI would be ~1.6x too weak for the plant (issue 6, item 3)."""
    m, d = HoverModel.load(), HoverModel.load(flapping=True)
    on9, on13 = T.tune_nonlinear(m), T.tune_nonlinear(m, design=d)
    # the shipped gains cross at 12 rad/s on the 13-state (plant-matching) channel; on the 9-state
    # channel the same loop is ~1.6x too strong at 12 rad/s (|G| 0.081 vs 0.0505)
    act, shipped = T.actuator_tf(m), nonlinear_gains().rate_rp
    assert abs(_loop_at(act * T.rate_channel(m, d, "p"), shipped, 12.0)) == pytest.approx(1.0, abs=1e-6)
    assert 1.45 < abs(_loop_at(act * T.rate_channel(m, m, "p"), shipped, 12.0)) < 1.75
    ratio = on13.rate_rp.kp / on9.rate_rp.kp
    assert 1.45 < ratio < 1.75, ratio
    assert on13.rate_yaw.kp == pytest.approx(on9.rate_yaw.kp, rel=1e-3)  # yaw has no flapping in it
    assert T.tune_nonlinear(HoverModel.load("demonstrator"), design=HoverModel.load("demonstrator", flapping=True)) \
        != on13


def test_pi_phase_margin_target_is_honoured(flapping, reports):
    m, d = HoverModel.load(), HoverModel.load(flapping=True)
    G = T.actuator_tf(m) * T.rate_channel(m, d, "p")
    pis = {pm: T.tune_pi(G, 12.0, pm) for pm in (20.0, 60.0, 75.0)}
    for pm, g in pis.items():
        L = _loop_at(G, g, 12.0)
        assert abs(L) == pytest.approx(1.0, abs=1e-9)
        assert 180.0 + np.degrees(np.angle(L)) == pytest.approx(pm, abs=1e-6)
    # less margin = an integral zero closer to crossover
    assert pis[20.0].ki / pis[20.0].kp > pis[60.0].ki / pis[60.0].kp > pis[75.0].ki / pis[75.0].kp > 0
    # and through the whole tuning: the coupled loop's phase margin follows the target
    spec = dict(T.NONLINEAR_SPEC, rate_rp=(12.0, 45.0))
    g45 = T.tune_nonlinear(m, spec, design=d)
    assert g45.rate_rp != nonlinear_gains().rate_rp
    # (on the fresh 13-state linearisation, which the shipped design model d matches: test_shipped_model)
    pm45 = loop_report(m, "nonlinear", "roll", gains=g45, analysed=flapping)["phase_margin_deg"]
    pm75 = reports["nonlinear", True]["loops"]["roll"]["phase_margin_deg"]
    assert pm45 < pm75 - 5.0, (pm45, pm75)
    # a target a PI cannot reach (it would need phase lead) is refused with the reachable range
    with pytest.raises(ValueError, match="reachable"):
        T.tune_pi(G, 12.0, 89.0)


def test_a_destabilising_gain_is_reported_unstable():
    m = HoverModel.load("ingenuity")
    g = override_gains(nonlinear_gains("ingenuity"), ["rate_rp.kp=2000"])
    assert max(closed_loop_poles(m, "nonlinear", g).real) > 0
    rep = margins_report(m, "nonlinear", gains=g)
    assert not rep["closed_loop_stable"]
    assert not rep["loops"]["roll"]["closed_loop_stable"]


def test_one_loop_report_is_the_reports_entry(flapping, reports):
    """``loop_report`` (in process, what the flight-vs-tool tests use, without the multiloop part) gives the
    report's own numbers (the CLI's), loop for loop."""
    m = HoverModel.load("ingenuity")
    for controller in ("nonlinear", "baseline"):
        for loop in ("roll", "heave"):
            assert loop_report(m, controller, loop, analysed=flapping) == reports[controller, True]["loops"][loop]
    assert loop_report(m, "baseline", "yaw") == reports["baseline", False]["loops"]["yaw"]


def test_margins_cli_json_and_nichols(margins_runs, reports):
    _, bad, plots = margins_runs
    d = reports["baseline", False]
    assert set(d["loops"]) == set(LOOPS)
    for r in d["loops"].values():
        assert set(r) >= {"crossover_rad_s", "gain_margin_db", "phase_margin_deg", "disk_gain_margin_db",
                          "disk_phase_margin_deg"}
    assert set(d["multiloop"]) >= {"disk_gain_margin_db", "disk_phase_margin_deg"}
    assert (plots / "nichols_baseline.png").read_bytes()[:4] == b"\x89PNG"
    assert bad.returncode == 2 and "unknown controller" in bad.stderr and "Traceback" not in bad.stderr
