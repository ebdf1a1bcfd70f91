"""Issue 6: property-based tests (hypothesis) over the command lines' argument space and over corrupted
model, parameter and flight-log files.

The property is the bad-input rule: a command either succeeds (exit 0) or prints exactly one line
``error: ...`` on stderr and exits with status 2 -- never a traceback, whatever the arguments or the file
contents.  The file loaders raise only their own one-line error types.  Kept fast: few examples each,
no deadline (the first call of a compiled kernel takes seconds), the expensive commands (fit, openloop,
margins on a good model) out of the generated space.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.hover_model import HoverModel, HoverModelError, shipped_path
from gcs_tools.cli import main as gcs_main
from gcs_tools.flightlog import FlightLogError, FlightRecord
from sitl import params as P
from sitl.analysis.__main__ import main as analysis_main
from sitl.analysis.linear_model import LinearModel, ModelFileError
from sitl.cliargs import SEED_MAX, seed

FAST = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

V_NAMES = [f.name for f in dataclasses.fields(P.VehicleParams)]
E_NAMES = [f.name for f in dataclasses.fields(P.EnvironmentParams)]
SPECS = {f.name: f for f in (*dataclasses.fields(P.VehicleParams), *dataclasses.fields(P.EnvironmentParams))}


def run_main(main, argv, capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


def assert_ok_or_one_line_error(rc, err, argv):
    assert rc in (0, 2), (argv, rc, err)
    assert "Traceback" not in err, (argv, err)
    if rc == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:"), (argv, err)


# ------------------------------------------------------------------------------ argument space

number_text = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**6, 10**6).map(str),
    st.sampled_from(["", "abc", "1e999", "-0", "0x10", "nan", "inf", " 3 ", "1,5", "0.34", "0.35", "0.4",
                     "1", "-1", "0.5", "60", "60.01", "9.99", "10.01"]),
)


def _in_range_value(name):
    lo, hi = SPECS[name].metadata["min"], SPECS[name].metadata["max"]
    return st.floats(lo, hi, allow_nan=False).map(repr)


set_item = st.one_of(
    st.tuples(st.sampled_from(V_NAMES + E_NAMES), number_text).map(lambda kv: f"{kv[0]}={kv[1]}"),
    st.sampled_from(V_NAMES + E_NAMES).flatmap(lambda n: _in_range_value(n).map(lambda v: f"{n}={v}")),
    st.text(max_size=12),                                    # no '=' at all, unknown names, unicode
)

option = st.one_of(
    st.tuples(st.just("--vehicle"), st.sampled_from(["ingenuity", "demonstrator", "nosuch", ""])),
    st.tuples(st.just("--density"), number_text),
    st.tuples(st.just("--set"), set_item),
    st.tuples(st.just("--json")),
    st.tuples(st.sampled_from(["--bogus", "-x", "--set"])),  # unknown flags, a flag without its value
)


@FAST
@given(cmd=st.sampled_from(["trim", "linearize", "params"]), opts=st.lists(option, max_size=4))
def test_analysis_cli_argument_space(capsys, cmd, opts):
    argv = [cmd] + [a for o in opts for a in o]
    rc, _, err = run_main(analysis_main, argv, capsys)
    assert_ok_or_one_line_error(rc, err, argv)


@FAST
@given(duration=number_text, step=number_text)
def test_openloop_duration_and_step_are_checked_before_running(capsys, duration, step):
    """Everything except a measurable duration and a usable step is refused up front (exit 2, nothing run)."""
    from sitl.analysis.openloop import MAX_DURATION, METRIC_WINDOW, T_STEP

    argv = ["openloop", "--duration", duration, "--step-deg", step, "--json"]
    try:
        d, s = float(duration), float(step)
    except ValueError:
        d = s = math.nan
    runnable = (math.isfinite(d) and T_STEP + METRIC_WINDOW[1] <= d <= MAX_DURATION
                and math.isfinite(s) and s != 0.0 and abs(s) <= math.degrees(P.preset("ingenuity")[0].cyclic_max))
    if runnable and d > 0.5:
        return   # a real run of seconds of plant time: covered by the ordinary tests
    rc, out, err = run_main(analysis_main, argv, capsys)
    assert_ok_or_one_line_error(rc, err, argv)
    if rc == 0:
        assert all(v is not None and np.isfinite(v) for ch in json.loads(out)["metrics"].values()
                   for v in ch.values())


@settings(max_examples=60, deadline=None, derandomize=True)
@given(text=st.one_of(st.integers(-2**70, 2**70).map(str), st.text(max_size=8)))
def test_seed_type_accepts_exactly_the_seeds_numpy_takes(text):
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is not None and 0 <= value <= SEED_MAX:
        assert seed(text) == value
        np.random.default_rng(seed(text))          # usable
    else:
        with pytest.raises(argparse.ArgumentTypeError):
            seed(text)


# ------------------------------------------------------------------------------ parameter files

@st.composite
def param_values(draw):
    names = draw(st.lists(st.sampled_from(V_NAMES + E_NAMES), unique=True, max_size=8))
    return {n: draw(st.floats(SPECS[n].metadata["min"], SPECS[n].metadata["max"], allow_nan=False))
            for n in names}


@FAST
@given(values=param_values())
def test_parameter_file_round_trip(tmp_path_factory, values):
    """What ``save`` writes (``params``/``fit --out``), ``--params`` reads back to the same values."""
    v, e = P.preset("ingenuity")
    try:
        v, e = P.with_overrides(v, e, values)
    except P.ParamError:
        return      # a combination the cross-checks refuse (collective range, flap couplings)
    path = tmp_path_factory.mktemp("params") / "p.json"
    P.save(path, v, e)
    assert P.load("ingenuity", params_file=path) == (v, e)
    assert P.load_file(path) == (v, e)
    # a preset's own dump gives no overrides; every changed value comes back as NAME=VALUE
    sets = P.parse_sets(P.file_overrides(path, "ingenuity"))
    base = {**dataclasses.asdict(P.preset("ingenuity")[0]), **dataclasses.asdict(P.preset("ingenuity")[1])}
    assert sets == {k: x for k, x in {**dataclasses.asdict(v), **dataclasses.asdict(e)}.items() if x != base[k]}


def _corrupt_json(draw, data):
    """One random corruption of a JSON object: a value replaced, a key dropped or added, or the text cut."""
    kind = draw(st.sampled_from(["replace", "drop", "add", "truncate", "bytes"]))
    junk = st.one_of(st.none(), st.booleans(), st.text(max_size=5), st.just([]), st.just({}),
                     st.floats(allow_nan=True, allow_infinity=True), st.just([[1e308] * 3] * 3),
                     st.integers(-10**30, 10**30))
    if kind in ("truncate", "bytes"):
        raw = json.dumps(data).encode()
        if kind == "truncate":
            return raw[:draw(st.integers(0, len(raw) - 1))]
        i = draw(st.integers(0, len(raw) - 1))
        return raw[:i] + draw(st.binary(min_size=1, max_size=3)) + raw[i + 1:]
    d = json.loads(json.dumps(data))
    target = d
    keys = list(target)
    # descend one level into a nested object at random (model "autopilot"/"meta" blocks, params blocks)
    nested = [k for k in keys if isinstance(target[k], dict) and target[k]]
    if nested and draw(st.booleans()):
        target = target[draw(st.sampled_from(nested))]
        keys = list(target)
    if kind == "drop" and keys:
        del target[draw(st.sampled_from(keys))]
    elif kind == "add":
        target[draw(st.text(max_size=6))] = draw(junk)
    elif keys:
        k = draw(st.sampled_from(keys))
        if isinstance(target[k], list) and target[k] and draw(st.booleans()):
            row = target[k][draw(st.integers(0, len(target[k]) - 1))]
            if isinstance(row, list) and row:
                row[draw(st.integers(0, len(row) - 1))] = draw(junk)
            else:
                target[k][0] = draw(junk)
        else:
            target[k] = draw(junk)
    return json.dumps(d, allow_nan=True).encode()


@FAST
@given(data=st.data())
def test_corrupted_parameter_files(tmp_path_factory, capsys, data):
    v, e = P.preset("ingenuity")
    raw = _corrupt_json(data.draw, {"vehicle": dataclasses.asdict(v), "environment": dataclasses.asdict(e)})
    path = tmp_path_factory.mktemp("bad") / "p.json"
    path.write_bytes(raw)
    try:
        P.load("ingenuity", params_file=path)
    except P.ParamError as exc:
        assert "\n" not in str(exc)
    rc, _, err = run_main(analysis_main, ["params", "--params", str(path), "--json"], capsys)
    assert_ok_or_one_line_error(rc, err, raw[:80])


# ------------------------------------------------------------------------------ model files

SHIPPED = json.loads(shipped_path("ingenuity").read_text())


@FAST
@given(data=st.data())
def test_corrupted_model_files(tmp_path_factory, capsys, data):
    raw = _corrupt_json(data.draw, SHIPPED)
    path = tmp_path_factory.mktemp("model") / "m.json"
    path.write_bytes(raw)
    # the loaders raise their own one-line errors only
    try:
        lm = LinearModel.load(path)
    except ModelFileError as exc:
        assert "\n" not in str(exc)
        lm = None
    try:
        hm = HoverModel.load("ingenuity", path)
    except HoverModelError as exc:
        assert "\n" not in str(exc)
        hm = None
    if hm is not None:
        assert np.all(np.isfinite(hm.A)) and np.all(np.isfinite(hm.B))
    # and the gap command against the shipped model: a number or one line
    argv = ["gap", str(shipped_path("ingenuity")), str(path), "--json"]
    rc, out, err = run_main(analysis_main, argv, capsys)
    assert_ok_or_one_line_error(rc, err, raw[:80])
    if rc == 0:
        assert lm is not None
        g = json.loads(out)
        assert 0.0 <= g["nugap"] <= g["gap"] + 1e-6 <= 1.0 + 1e-6


# ------------------------------------------------------------------------------ flight logs

def _good_record(n=30):
    t = np.linspace(0.0, 3.0, n)
    pos = np.column_stack([np.sin(t), 0 * t, -3 + 0.1 * t])
    return dict(t=t, position=pos, reference=pos + 0.01, yaw=0 * t, yaw_ref=0 * t,
                u=np.tile([0.16, 0.0, 0.0, 0.0], (n, 1)), saturated=np.zeros(n, bool),
                limits=np.array([-0.07, 0.31, 0.17]), gust=np.array([1.0, 2.0]), title=np.array("t"))


array_junk = st.one_of(
    st.integers(0, 5).map(np.zeros),
    st.tuples(st.integers(0, 40), st.integers(1, 5)).map(np.ones),
    st.just(np.array([np.nan, 1.0, 2.0])),
    st.just(np.array(["a", "b"])),
    st.just(np.array(3.0)),
    st.just(np.arange(30)[::-1].astype(float)),
    st.just(np.zeros(30, dtype=complex)),
)


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(data=st.data())
def test_corrupted_flight_logs(tmp_path_factory, capsys, data):
    rec = _good_record()
    kind = data.draw(st.sampled_from(["replace", "drop", "bytes"]))
    d = tmp_path_factory.mktemp("log")
    path = d / "log.npz"
    if kind == "replace":
        rec[data.draw(st.sampled_from(sorted(rec)))] = data.draw(array_junk)
        np.savez(path, **rec)
    elif kind == "drop":
        del rec[data.draw(st.sampled_from(sorted(k for k in rec if k != "title")))]
        np.savez(path, **rec)
    else:
        np.savez(path, **rec)
        raw = path.read_bytes()
        i = data.draw(st.integers(0, len(raw) - 1))
        path.write_bytes(raw[:i] + data.draw(st.binary(min_size=1, max_size=4)) + raw[i + 1:])
    try:
        FlightRecord.load(path)
        loads = True
    except FlightLogError as exc:
        assert "\n" not in str(exc)
        loads = False
    rc, _, err = run_main(gcs_main, ["plot", str(path), "--out", str(d / "png")], capsys)
    assert_ok_or_one_line_error(rc, err, kind)
    assert (rc == 0) == loads, (rc, err)
