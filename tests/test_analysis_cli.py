"""The analysis CLI: exact interface forms and bad input (one line, exit 2, no traceback)."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from proc_helpers import run_many

from sitl import params

PY = [sys.executable, "-m", "sitl.analysis"]


def run(*args, ok=True):
    p = subprocess.run([*PY, *args], capture_output=True, text=True, timeout=300)
    if ok:
        assert p.returncode == 0, p.stderr
    return p


def runs(*arg_lists, ok=True):
    """``run`` for each argument list, side by side (independent commands: one per core)."""
    out = run_many([[*PY, *a] for a in arg_lists], timeout=300)
    if ok:
        for a, p in zip(arg_lists, out, strict=True):
            assert p.returncode == 0, (a, p.stderr)
    return out


def test_params_lists_every_parameter_with_units_range_source():
    p_ing, p_demo = runs(["params", "--json"], ["params", "--vehicle", "demonstrator", "--json"])
    out = json.loads(p_ing.stdout)
    names = {f.name for f in dataclasses.fields(params.VehicleParams)} | {
        f.name for f in dataclasses.fields(params.EnvironmentParams)}
    assert set(out) == names
    for spec in out.values():
        assert set(spec) >= {"value", "units", "min", "max", "source"}
        assert spec["min"] <= spec["value"] <= spec["max"]
    demo = json.loads(p_demo.stdout)
    assert demo["mass"]["value"] == 0.765 and "765" in demo["mass"]["source"]


def test_trim_json_keys_and_density_option():
    keys = {"thrust_upper_N", "thrust_lower_N", "weight_N", "torque_upper_Nm", "torque_lower_Nm",
            "theta_s0_deg", "theta_a0_deg", "collective_upper_deg", "collective_lower_deg", "power_W",
            "inflow_upper", "inflow_lower"}
    lo, hi = (json.loads(p.stdout) for p in runs(["trim", "--density", "0.0145", "--json"],
                                                 ["trim", "--density", "0.0185", "--set", "mass=1.8", "--json"]))
    assert keys <= set(lo)
    assert lo["theta_s0_deg"] > hi["theta_s0_deg"]  # thinner air needs more collective
    # momentum theory at fixed rotor speed: inflow ratio ~ sqrt(C_T/2) ~ rho^-1/2
    assert lo["inflow_upper"] / hi["inflow_upper"] == pytest.approx((0.0185 / 0.0145) ** 0.5, rel=0.02)


def test_linearize_writes_model_file_that_gap_reads(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    pa, _ = runs(["linearize", "--out", str(a), "--json"],
                 ["linearize", "--set", "flap_time_constant=0.3", "--set", "hub_stiffness=380", "--out", str(b),
                  "--json"])
    d = json.loads(pa.stdout)
    assert d["states"] == ["u", "v", "w", "phi", "theta", "psi", "p", "q", "r"]
    assert d["inputs"] == ["theta_s0", "theta_lc", "theta_ls", "theta_a0"]
    assert np.array(d["M"]).shape == (9, 9) and np.array(d["G"]).shape == (9, 4)
    assert len(d["eigenvalues"]) == 9 and json.loads(a.read_text())["F"] == d["F"]
    same, ab, ba = (json.loads(p.stdout) for p in runs(["gap", str(a), str(a), "--json"],
                                                       ["gap", str(a), str(b), "--json"],
                                                       ["gap", str(b), str(a), "--json"]))
    assert same["gap"] < 1e-6 and same["nugap"] < 1e-6
    assert 0 < ab["nugap"] <= ab["gap"] + 1e-6 <= 1.0 + 1e-6
    assert ab["gap"] == pytest.approx(ba["gap"], abs=1e-6)


def test_fit_recovers_perturbed_parameters(tmp_path):
    ident = tmp_path / "ident.json"
    true = {"flap_time_constant": 0.29, "hub_stiffness": 380.0, "interaction": 0.88, "inertia_xx": 0.041,
            "flap_coupling_ab": 52.0}
    sets = [x for k, v in true.items() for x in ("--set", f"{k}={v}")]
    run("linearize", *sets, "--out", str(ident), "--json")
    res = json.loads(run("fit", str(ident), "--json").stdout)
    assert res["gap_before"] > 0.05
    assert res["gap_after"] < 0.05 and res["gap_after"] < res["gap_before"] / 10
    p = res["parameters"]
    assert set(p) >= set(true)
    # parameters the hover model identifies on its own come back close to the truth
    assert p["interaction"]["after"] == pytest.approx(true["interaction"], rel=0.03)
    assert p["flap_time_constant"]["after"] == pytest.approx(true["flap_time_constant"], rel=0.05)


def test_openloop_plot_and_data(tmp_path):
    png = tmp_path / "ol.png"
    d = json.loads(run("openloop", "--plot", str(png), "--duration", "0.6", "--json").stdout)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    m = d["metrics"]
    # on-axis moments after a positive cyclic step are positive (right roll, nose up) in both models
    assert m["theta_lc"]["L_nonlinear_Nm"] > 0 and m["theta_ls"]["M_nonlinear_Nm"] > 0
    assert m["theta_lc"]["relative_difference"] < 0.35
    ch = d["responses"]["channels"]["theta_lc"]
    assert set(ch) == {"nonlinear", "linear", "linear_flapping"}


BAD_INPUT = [
    (("trim", "--vehicle", "zeppelin", "--json"), "unknown vehicle"),
    (("trim", "--set", "warp_drive=1", "--json"), "unknown parameter"),
    (("trim", "--set", "mass=-3", "--json"), "outside its range"),
    (("trim", "--set", "mass=abc", "--json"), "not a number"),
    (("trim", "--set", "mass", "--json"), "NAME=VALUE"),
    (("trim", "--density", "0.003", "--json"), "no hover trim"),
    (("params", "--set", "collective_min=0.4", "--json"), "collective_min"),
]
WRONG_ARGV = [
    ["-m", "sitl.analysis", "trim", "--density", "abc"],
    ["-m", "sitl.analysis", "frobnicate"],
    ["-m", "sitl.scenarios", "run"],
    ["-m", "sitl.scenarios", "run", "hover-steps", "--seed", "x"],
    ["-m", "autopilot.control.design", "margins"],
]


@pytest.fixture(scope="module")
def bad_runs():
    """Every command of BAD_INPUT and WRONG_ARGV run once, side by side; each case is still its own test."""
    out = run_many([*([*PY, *a] for a, _ in BAD_INPUT), *([sys.executable, *a] for a in WRONG_ARGV)], timeout=300)
    return {"bad": out[:len(BAD_INPUT)], "wrong": out[len(BAD_INPUT):]}


@pytest.mark.parametrize("case", range(len(BAD_INPUT)), ids=[n for _, n in BAD_INPUT])
def test_bad_input_is_one_clear_line(case, bad_runs):
    _, needle = BAD_INPUT[case]
    p = bad_runs["bad"][case]
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0]


def test_bad_model_files(tmp_path):
    good = tmp_path / "good.json"
    run("linearize", "--out", str(good), "--json")
    cases = {
        "notjson.json": "this is not json",
        "array.json": "[1, 2, 3]",
        "missing.json": json.dumps({"states": ["u"], "inputs": ["x"], "M": [[1]]}),
        "shape.json": json.dumps({**json.loads(good.read_text()), "G": [[1, 2]]}),
        "nan.json": json.loads(good.read_text()) | {"F": [[float("nan")] * 9] * 9},
        "singular.json": json.loads(good.read_text()) | {"M": [[0.0] * 9] * 9},
    }
    for name, content in cases.items():
        (tmp_path / name).write_text(content if isinstance(content, str) else json.dumps(content))
    *bad, absent, fit = runs(*(["gap", str(good), str(tmp_path / name), "--json"] for name in cases),
                             ["gap", str(good), str(tmp_path / "absent.json")],
                             ["fit", str(tmp_path / "notjson.json"), "--json"], ok=False)
    for name, p in zip(cases, bad, strict=True):
        assert p.returncode == 2 and "Traceback" not in p.stderr, (name, p.stderr)
        assert p.stderr.startswith("error:") and len(p.stderr.strip().splitlines()) == 1
    assert absent.returncode == 2 and "cannot read" in absent.stderr
    assert fit.returncode == 2 and "not valid JSON" in fit.stderr


@pytest.mark.parametrize("case", range(len(WRONG_ARGV)), ids=[" ".join(a[1:]) for a in WRONG_ARGV])
def test_wrong_cli_arguments_are_one_line_errors(case, bad_runs):
    p = bad_runs["wrong"][case]
    assert p.returncode == 2 and "Traceback" not in p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:")
