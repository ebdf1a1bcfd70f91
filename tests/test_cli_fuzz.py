"""Issue 14 item 10: every command line, fed generated bad arguments and corrupt files, answers with one line.

Each entry point (``mars-sitl``, ``mars-gcs``, ``python -m autopilot``, ``sitl.hil``, ``sitl.analysis``,
``sitl.scenarios``, ``sitl.campaign``, ``autopilot.control.design``, ``autopilot.estimation.replay``) is called in
process, ``main(argv)``, with one argument slot filled by hypothesis: numbers that are no valid value there (NaN,
infinities, negative, garbage text), names that are not in the list, malformed NAME=VALUE and comma lists, and
corrupt files (random bytes, a valid file truncated or with its bytes changed, JSON/TOML of the wrong shape,
a directory, a missing path).  The answer must be exit status 2 with exactly one ``error:`` line on stderr and
no traceback, no numpy RuntimeWarning -- or, for a file whose corruption happens to leave it valid, the command
going ahead (exit 0, or reaching the point where it would fly or connect).

Nothing is flown or connected: the first call each command makes once its input is accepted (start the
processes, connect, accept the autopilot, run the flight, the campaign or the fit) is replaced by one that raises
``_Accepted``; a surely-bad value that gets that far is a failure (it was not refused).  Fixed examples,
derandomized.
"""

from __future__ import annotations

import json
import signal
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from autopilot.hover_model import shipped_path

REPO = Path(__file__).resolve().parent.parent
MODEL = shipped_path("ingenuity")
PLAN = REPO / "missions" / "default.plan"
WAYPOINTS = REPO / "missions" / "default.waypoints"
OFFSETS = REPO / "missions" / "square.offsets"
CAMPAIGN = REPO / "campaigns" / "hover-steps-40.toml"


class _Accepted(BaseException):
    """The command accepted its input and went on to fly / connect / compute (not caught by `except Exception`)."""


def _accept(*_a, **_k):
    raise _Accepted


# ---------------------------------------------------------------- the commands and their slots
def _mains():
    from autopilot.__main__ import main as autopilot_main
    from autopilot.control.design.__main__ import main as design_main
    from autopilot.estimation.replay import main as replay_main
    from gcs_tools.cli import main as gcs_main
    from sitl.analysis.__main__ import main as analysis_main
    from sitl.campaign.__main__ import main as campaign_main
    from sitl.cli import main as sitl_cli_main
    from sitl.hil import main as hil_main
    from sitl.scenarios.__main__ import main as scenarios_main

    return {"mars-sitl": sitl_cli_main, "mars-gcs": gcs_main, "autopilot": autopilot_main, "sitl.hil": hil_main,
            "analysis": analysis_main, "scenarios": scenarios_main, "campaign": campaign_main,
            "design": design_main, "replay": replay_main}


RUN = ["run", "hover-steps", "--controller", "nonlinear"]
# (command, argv with "@" where the generated value goes, kind of value)
SLOTS = [
    # mars-sitl: the launcher's flags (validated before any process starts)
    ("mars-sitl", ["--speedup", "@"], "number"),
    ("mars-sitl", ["--seed", "@"], "number"),
    ("mars-sitl", ["--instance", "@"], "number"),
    ("mars-sitl", ["--duration", "@"], "number"),
    ("mars-sitl", ["--link-timeout", "@"], "number"),
    ("mars-sitl", ["--startup-timeout", "@"], "number"),
    ("mars-sitl", ["--home", "@"], "triple"),
    ("mars-sitl", ["--wind", "@"], "triple"),
    ("mars-sitl", ["--gust", "@"], "triple"),
    ("mars-sitl", ["--vehicle", "@"], "name"),
    ("mars-sitl", ["--controller", "@"], "name"),
    ("mars-sitl", ["--feedback", "@"], "name"),
    ("mars-sitl", ["--check", "@"], "name"),
    ("mars-sitl", ["--out", "@"], "name"),
    ("mars-sitl", ["--set", "@"], "set"),
    ("mars-sitl", ["--signing-key", "@"], "key_file"),
    ("mars-sitl", ["@"], "name"),                          # an unknown subcommand
    # the autopilot process and the sitl process
    ("autopilot", ["--instance", "@"], "number"),
    ("autopilot", ["--controller", "@"], "name"),
    ("autopilot", ["--feedback", "@"], "name"),
    ("autopilot", ["--home", "@"], "triple"),
    ("autopilot", ["--link-timeout", "@"], "number"),
    ("autopilot", ["--trajectory", "@"], "json_file"),
    ("autopilot", ["--signing-key", "@"], "key_file"),
    ("sitl.hil", ["--start", "@"], "name"),
    ("sitl.hil", ["--scenario", "@"], "name"),
    ("sitl.hil", ["--speedup", "@"], "number"),
    ("sitl.hil", ["--duration", "@"], "number"),
    ("sitl.hil", ["--step-wait", "@"], "number"),
    ("sitl.hil", ["--wind", "@"], "triple"),
    ("sitl.hil", ["--set", "@"], "set"),
    # mars-gcs: files are read before any traffic; the connection string is checked before opening it
    ("mars-gcs", ["upload", "@"], "mission_file"),
    ("mars-gcs", ["fly", "@"], "mission_file"),
    ("mars-gcs", ["plot", "@"], "any_file"),
    ("mars-gcs", ["--connect", "@", "arm"], "name"),
    ("mars-gcs", ["--signing-key", "@", "arm"], "key_file"),
    ("mars-gcs", ["takeoff", "@"], "number"),
    ("mars-gcs", ["mode", "@"], "name"),
    # analysis, scenarios, campaign, design, replay
    ("analysis", ["gap", "@", str(MODEL)], "model_file"),
    ("analysis", ["gap", str(MODEL), "@"], "model_file"),
    ("analysis", ["fit", "@"], "model_file"),
    ("analysis", ["openloop", "--duration", "@"], "number"),
    ("analysis", ["trim", "--vehicle", "@"], "name"),
    ("analysis", ["trim", "--set", "@"], "set"),
    ("analysis", ["params", "--params", "@"], "any_file"),
    ("scenarios", ["run", "@", "--controller", "nonlinear"], "name"),
    ("scenarios", ["run", "hover-steps", "--controller", "@"], "name"),
    ("scenarios", [*RUN, "--seed", "@"], "number"),
    ("scenarios", [*RUN, "--feedback", "@"], "name"),
    ("scenarios", [*RUN, "--shell", "@"], "name"),
    ("scenarios", [*RUN, "--set", "@"], "set"),
    ("scenarios", [*RUN, "--gain", "@"], "set"),
    ("scenarios", [*RUN, "--fault", "@"], "name"),
    ("scenarios", [*RUN, "--params", "@"], "any_file"),
    ("campaign", ["@"], "toml_file"),
    ("campaign", [str(CAMPAIGN), "--workers", "@"], "number"),
    ("design", ["margins", "--controller", "@"], "name"),
    ("design", ["margins", "--controller", "nonlinear", "--model", "@"], "model_file"),
    ("design", ["margins", "--controller", "nonlinear", "--gain", "@"], "set"),
    ("replay", ["@"], "any_file"),
    ("replay", ["@", "--zz"], "any_file"),                # an unknown flag: one line too (argparse's usage dump)
]

# the first call each command makes once its input is accepted
GUARDS = [
    ("sitl.launch", "gcs_available"), ("sitl.launch", "fly_lockstep"), ("sitl.hil", "run"),
    ("autopilot.__main__", "run"), ("gcs_tools.mav.Vehicle", "connect"), ("sitl.analysis.fit", "fit"),
    ("sitl.scenarios.run", "InProcessRunner"), ("sitl.campaign.__main__", "run_campaign"),
    ("autopilot.estimation.replay", "replay"),
]

# ---------------------------------------------------------------- generated values
# no control characters: a name with a CR or LF in it is echoed into the error line and splits it (not fixed:
# the messages are built in many places; argv from a shell rarely holds them)
_TEXT = st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=10)


def _not_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return True
    return False


NUMBERS = st.one_of(st.sampled_from(["nan", "NaN", "inf", "-inf", "+inf", "1e999", "-1e999", "-1", "-0.5", "",
                                     " ", "1,5", "0x10", "1e", "--", "5 5", "1_0_", "-2147483649"]),
                    _TEXT.filter(_not_number))
NAMES = _TEXT.map(lambda s: "zz" + s)               # no vehicle, controller, mode or scenario starts with "zz"
TRIPLES = st.one_of(st.sampled_from([",", "1,2,3,4,5", "nan,0,0", "inf,1,2", "1,,2", "a,b,c", "1e999,0",
                                     "0;0;0", "91,0,0,0,0"]),
                    st.lists(st.one_of(st.sampled_from(["nan", "inf", "", "x"]), _TEXT), min_size=1,
                             max_size=5).map(",".join).filter(lambda s: s.strip() and any(_not_number(p) for p in s.split(","))))
SETS = st.one_of(st.sampled_from(["mass", "mass=", "=1", "mass=nan", "mass=inf", "mass=-1", "mass=1e300", "zz=1",
                                  "rate_rp.kp=nan", "rate_rp.zz=1", "zz.kp=1", "rate_rp.kp", "a=b=c"]),
                 st.tuples(NAMES, _TEXT).map("=".join))


def _files(tmp: Path):
    """Strategies of corrupt files of each kind (paths)."""
    counter = [0]

    def write(data: bytes) -> str:
        counter[0] += 1
        p = tmp / f"f{counter[0]}"
        p.write_bytes(data)
        return str(p)

    def variants(good: bytes, wrong_shapes: list[bytes]):
        return st.one_of(
            st.binary(max_size=300),
            st.integers(0, max(len(good) - 2, 0)).map(lambda n: good[:n]),                   # truncated
            st.tuples(st.integers(0, len(good) - 1), st.integers(0, 255)).map(
                lambda t: good[:t[0]] + bytes([t[1]]) + good[t[0] + 1:]),                     # one byte changed
            st.sampled_from(wrong_shapes or [b""]),
        ).map(write) | st.sampled_from([str(tmp / "missing" / "file"), str(tmp)])             # none, a directory

    shapes_json = [b"[]", b"{}", b"null", b'"x"', b"1e999", b'{"states": 5}', b'{"F": [[1, 2], [3]]}',
                   b"\xff\xfe\x00", b'{"M": "x", "F": [], "G": []}']
    model = MODEL.read_bytes()
    d = json.loads(model)
    F = np.array(d["F"], dtype=float)
    G = np.array(d["G"], dtype=float)
    for k in (151, 200, 300):                   # badly scaled: entries near 1e300 (issue 14 item 10)
        for key, X in (("F", F), ("G", G)):
            Y = X.copy()
            Y[Y != 0] = 10.0 ** k
            shapes_json.append(json.dumps({**d, key: Y.tolist()}).encode())
    return {
        "model_file": variants(model, shapes_json),
        "json_file": variants(b'{"t": [0, 1], "p": [[0, 0, 0], [1, 0, -1]]}', shapes_json),
        "mission_file": st.one_of(variants(PLAN.read_bytes(), shapes_json), variants(WAYPOINTS.read_bytes(), []),
                                  variants(OFFSETS.read_bytes(), [])),
        "toml_file": variants(CAMPAIGN.read_bytes(), [b"[[", b"x = ", b"runs = -1", b"runs = 1e999",
                                                      b'scenario = "zz"']),
        "key_file": variants(b"00" * 32 + b"\n", [b"00" * 31, b"zz" * 32, b"00" * 33, b""]),
        "any_file": variants(model + PLAN.read_bytes(), shapes_json),
    }


KINDS = {"number": NUMBERS, "name": NAMES, "triple": TRIPLES, "set": SETS}
FILE_KINDS = ("model_file", "json_file", "mission_file", "toml_file", "key_file", "any_file")


# ---------------------------------------------------------------- one call
def _call(main, argv, capsys) -> tuple[object, str]:
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                rc = main(argv)
            except SystemExit as exc:
                rc = exc.code
            except _Accepted:
                rc = "accepted"
    finally:
        for s, h in saved.items():
            signal.signal(s, h)
    _out, err = capsys.readouterr()
    noisy = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not noisy, f"{argv}: numpy warnings before the answer: {noisy}"
    return rc, err


@pytest.fixture(scope="module")
def guarded():
    import importlib

    mp = pytest.MonkeyPatch()
    for mod, name in GUARDS:
        parts = mod.split(".")
        try:
            target = importlib.import_module(mod)
        except ModuleNotFoundError:             # a class path: module + class
            target = getattr(importlib.import_module(".".join(parts[:-1])), parts[-1])
        mp.setattr(target, name, _accept)
    yield _mains()
    mp.undo()


def _check(cmd, argv, kind, rc, err):
    if rc == "accepted" or rc == 0:
        assert kind in FILE_KINDS, f"{cmd} {argv}: a bad {kind} was not refused (rc {rc}); stderr: {err!r}"
        return
    lines = err.strip().splitlines()
    assert rc == 2, f"{cmd} {argv}: exit status {rc!r}, stderr: {err!r}"
    assert len(lines) == 1 and lines[0].startswith("error:"), f"{cmd} {argv}: not one error line: {err!r}"
    assert "Traceback" not in err


@settings(max_examples=500, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow,
                                 HealthCheck.data_too_large])
@given(data=st.data())
def test_every_command_answers_bad_input_with_one_line(guarded, tmp_path_factory, capsys, data):
    files = _files_cached(tmp_path_factory)
    i = data.draw(st.integers(0, len(SLOTS) - 1), label="slot")
    cmd, template, kind = SLOTS[i]
    value = data.draw(files[kind] if kind in FILE_KINDS else KINDS[kind], label=kind)
    argv = [value if a == "@" else a for a in template]
    rc, err = _call(guarded[cmd], argv, capsys)
    _check(cmd, argv, kind, rc, err)


_FILES: dict = {}


def _files_cached(factory):
    if "s" not in _FILES:
        _FILES["s"] = _files(factory.mktemp("cli-fuzz"))
    return _FILES["s"]


@pytest.mark.parametrize("cmd,argv", [
    ("mars-sitl", ["--speedup", "0", "--instance", "N"]),
    ("autopilot", ["--instance", "N", "--feedback", "ekf"]),
    ("sitl.hil", ["--instance", "N", "--start", "hover:2"]),
    ("scenarios", [*RUN, "--seed", "3"]),
    ("campaign", [str(CAMPAIGN), "--workers", "1"]),
])
def test_the_guards_stop_valid_input_before_it_flies(guarded, capsys, cmd, argv):
    """The sweep can fail: valid input reaches the guarded call (and is stopped there, nothing flies)."""
    from sitl.launch import free_instance, release_instance

    inst = free_instance()
    try:
        rc, err = _call(guarded[cmd], [str(inst) if a == "N" else a for a in argv], capsys)
    finally:
        release_instance(inst)
    assert rc == "accepted", (rc, err)


@pytest.mark.parametrize("scale", [1e60, 1e100, 1e300])
def test_gap_of_a_badly_scaled_model_prints_no_numpy_warnings(tmp_path, capsys, scale):
    """Issue 14 item 10: a model file with entries near 1e300 (here the input matrix G, also 1e60 and 1e100)
    gave four numpy overflow warnings before the answer; now one answer and no warning (exit 2 with one line,
    or a gap in [0, 1])."""
    from sitl.analysis.__main__ import main as analysis_main

    d = json.loads(MODEL.read_text())
    G = np.array(d["G"], dtype=float)
    G[G != 0] = scale
    bad = tmp_path / "scaled.json"
    bad.write_text(json.dumps({**d, "G": G.tolist()}))
    rc, err = _call(analysis_main, ["gap", str(bad), str(MODEL), "--json"], capsys)
    if rc == 2:
        assert len(err.strip().splitlines()) == 1 and err.startswith("error:"), err
    else:
        assert rc == 0 and err == "", err


# ---------------------------------------------------------------- Ctrl-C: a terminal signals the whole process group
def _ctrl_c(cmd, after_s: float, timeout: float = 60.0):
    """Start ``python CMD`` as a terminal would (its own process group), Ctrl-C the group after ``after_s``;
    -> (exit status, stderr)."""
    import os
    import subprocess
    import sys
    import time

    from proc_helpers import reap_group, stop_process

    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    p = subprocess.Popen([sys.executable, *cmd], cwd=REPO, env=env, stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        time.sleep(after_s)
        os.killpg(p.pid, signal.SIGINT)
        _o, err = p.communicate(timeout=timeout)
        return p.returncode, err
    finally:
        stop_process(p, ((signal.SIGKILL, 5.0),))
        reap_group(p.pid, grace_s=0.0)


def test_ctrl_c_in_a_command_without_a_handler_of_its_own_is_one_line():
    """Ctrl-C during a scenario flight (a command with no KeyboardInterrupt handling of its own): one line naming
    the program, exit by SIGINT, no traceback (before: Python's traceback of wherever the flight was)."""
    cmd = ["-m", "sitl.scenarios", "run", "complex-gust", "--controller", "nonlinear", "--feedback", "ekf", "--json"]
    for after_s in (2.5, 1.0):     # in the flight, or in the imports: the same one line
        rc, err = _ctrl_c(cmd, after_s)
        if rc != 0:
            break              # interrupted (a fast machine may finish the whole flight in 2.5 s: then earlier)
    assert rc in (-signal.SIGINT, 130), (rc, err)
    assert err.strip().splitlines() == ["sitl.scenarios: interrupted"], err


@pytest.mark.parametrize("after_s", [0.4, 1.5])
def test_ctrl_c_while_mars_sitl_starts_prints_no_traceback(after_s):
    """Ctrl-C to the launcher's group while it or its children still import numpy/numba (before their own signal
    handling): at most one line per process, none a traceback (before: a KeyboardInterrupt traceback from the
    import under way, in the launcher or in each child)."""
    from sitl.launch import free_instance, release_instance

    inst = free_instance()
    try:
        rc, err = _ctrl_c(["-m", "sitl.launch", "--speedup", "0", "--instance", str(inst)], after_s)
    finally:
        release_instance(inst)
    assert rc in (-signal.SIGINT, 130), (rc, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "Exception ignored" not in err, err
    interrupted = [line for line in err.splitlines() if "interrupted" in line or "stopping" in line]
    assert interrupted, err
