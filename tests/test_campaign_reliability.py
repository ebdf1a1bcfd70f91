"""The campaign engine keeps every result and mixes none (issue 14 item 8), on stand-in jobs
(sitl/campaign/standin.py: no flight, a sleep or an os._exit in the worker):

- a run that kills its worker costs no other run anything: 0 innocent failures, the guilty run recorded
  as failed (its reason, seed and values) after being flown alone, and not flown again on resume;
- kill -9 of the campaign process leaves none of its processes (pool workers, resource tracker) behind;
- Ctrl-C: every run that started is either finished and stored (tests/test_campaign.py), or (second
  Ctrl-C) listed as not run;
- a Dask scheduler without workers is a one-line error after --worker-timeout; a Dask worker with other
  code refuses to fly; a resume refuses records of other code (unless --accept-other-code);
- the submission window is bounded and the jobs are generated lazily;
- result files are readable by the group (the umask's mode, not mkstemp's 0600);
- every malformed value of a campaign file is a one-line ``FILE:LINE: key: why`` (hypothesis);
- the tuned-gain cache key follows the allocation and hover-model code the tuning uses.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import stat
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from sitl.campaign import CampaignError, load_campaign, parse_campaign, run_campaign, standin
from sitl.campaign.__main__ import main
from sitl.campaign.execute import MAX_ATTEMPTS, Engine
from sitl.campaign.fingerprint import code_fingerprint
from sitl.campaign.run import jobs_for

TEXT = """\
scenario = "hover-steps"
runs = {runs}
seed = 2
[dispersions]
air_density = {{ dist = "uniform", low = 0.0145, high = 0.0185 }}
"""


def write(tmp_path, runs, name="c.toml") -> str:
    p = tmp_path / name
    p.write_text(TEXT.format(runs=runs))
    return str(p)


def starts(log: Path) -> Counter:
    return Counter(int(x) for x in log.read_text().split()) if log.exists() else Counter()


# --------------------------------------------------------------------------- a run that breaks its pool

def test_one_pool_breaking_run_fails_alone_and_innocent_runs_all_succeed(tmp_path, monkeypatch):
    log = tmp_path / "starts.log"
    monkeypatch.setenv("MARS_STANDIN_DIE_AT", "7")
    monkeypatch.setenv("MARS_STANDIN_SLEEP_S", "0.05")
    monkeypatch.setenv("MARS_STANDIN_LOG", str(log))
    path, out = write(tmp_path, 20), tmp_path / "out"
    camp = load_campaign(path)
    # code: a fixed fingerprint, so that an edit of the tree between the two calls is no mismatch
    res = run_campaign(camp, out, workers=2, progress=False, plots=False, job_fn=standin.nap, code="c0de")
    assert len(res["runs"]) == 20 and res["failures"] == 1  # innocent failures: 0
    bad = [r for r in res["runs"] if r["error"]]
    assert [r["index"] for r in bad] == [7]
    r7 = bad[0]
    assert r7["seed"] == camp.run_seed(7) and r7["values"] == camp.values(7)
    assert "worker process exited with status 3" in r7["error"] and "alone in its pool" in r7["error"]
    n = starts(log)
    assert n[7] == MAX_ATTEMPTS  # charged only for the breaks it was running in: the pool's, then its own
    # the other runs started once, except those running beside it when it broke (flown again alone)
    twice = [i for i, k in n.items() if i != 7 and k == 2]
    assert len(twice) <= 1 and all(k <= 2 for k in n.values()) and set(n) == set(range(20))
    disk = json.loads((out / "runs" / "0007.json").read_text())
    assert disk["worker_died"] is True and disk["engine_failure"] is False
    # resume: nothing flies again (the guilty run is a result, not an engine failure to retry)
    log.unlink()
    again = run_campaign(camp, out, workers=2, progress=False, plots=False, job_fn=standin.nap, code="c0de")
    assert again["resumed"] == 20 and again["failures"] == 1 and not log.exists()


def test_window_bounds_the_runs_in_flight_and_jobs_are_drawn_lazily(tmp_path):
    camp = load_campaign(write(tmp_path, 300))
    drawn = []

    def jobs():
        for j in jobs_for(camp, range(camp.runs)):
            drawn.append(j.index)
            yield j

    eng = Engine("local", 1, window=3)
    seen, at_first = [], None
    for rec in eng.run(jobs(), fn=standin.instant):
        if rec is None:
            assert drawn == [0]  # only the first job, to know the campaign is not empty
            continue
        if at_first is None:
            at_first = len(drawn)
        seen.append(rec["index"])
        assert len(drawn) - len(seen) <= 3  # never more than the window submitted and not collected
    assert at_first <= 4 and sorted(seen) == list(range(300))


# --------------------------------------------------------------------------- processes and signals

def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has exited (waiting for init to reap it)


def _start(tmp_path, runs, sleep_s, workers=2, extra=()):
    path, out = write(tmp_path, runs), tmp_path / "out"
    env = {**os.environ, "MARS_STANDIN_SLEEP_S": str(sleep_s), "MARS_STANDIN_LOG": str(tmp_path / "starts.log")}
    p = subprocess.Popen([sys.executable, "-m", "sitl.campaign", path, "--workers", str(workers), "--out", str(out),
                          "--no-plots", "--job", "sitl.campaign.standin:nap", *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    return p, path, out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_kill_9_of_the_campaign_leaves_no_worker_nor_resource_tracker(tmp_path):
    p, _, _ = _start(tmp_path, 8, 60.0)
    try:
        t0 = time.monotonic()
        kids: list[int] = []
        while len(kids) < 3:  # two pool workers and the resource tracker
            assert p.poll() is None and time.monotonic() - t0 < 60, p.communicate()
            time.sleep(0.1)
            kids = _children(p.pid)
        while not (tmp_path / "starts.log").exists() or len(starts(tmp_path / "starts.log")) < 2:
            assert time.monotonic() - t0 < 60
            time.sleep(0.1)
        kids = _children(p.pid)
        p.kill()
        p.wait(timeout=10)
        t1 = time.monotonic()
        while any(_alive(k) for k in kids) and time.monotonic() - t1 < 5.0:
            time.sleep(0.05)
        orphans = [k for k in kids if _alive(k)]
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate()
    for k in orphans:  # clean up before failing (only the PIDs this test saw start)
        os.kill(k, signal.SIGKILL)
    assert len(kids) >= 3 and orphans == []


def _wait_for_starts(p, log: Path, n: int, limit_s: float = 60.0):
    t0 = time.monotonic()
    while len(starts(log)) < n:
        assert p.poll() is None and time.monotonic() - t0 < limit_s, p.communicate()
        time.sleep(0.05)


def test_second_ctrl_c_abandons_the_runs_in_flight_and_lists_them(tmp_path):
    """(The first Ctrl-C, which lets the runs in flight finish and keeps them: tests/test_campaign.py.)"""
    p, _, out = _start(tmp_path, 12, 60.0)
    log = tmp_path / "starts.log"
    try:
        _wait_for_starts(p, log, 2)
        p.send_signal(signal.SIGINT)
        time.sleep(0.5)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130 and took < 20, err
    assert "interrupt: finishing the runs in flight" in err and "interrupt: abandoning the runs in flight" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs_done"] == 0 and summary["not_run"] == 12
    assert set(starts(log)) <= set(summary["abandoned_runs"])  # each run that started is listed as not run


# --------------------------------------------------------------------------- code fingerprints, Dask

def test_records_carry_the_code_fingerprint_and_resume_refuses_other_code(tmp_path, capsys):
    path, out = write(tmp_path, 4), tmp_path / "out"
    camp = load_campaign(path)
    run_campaign(camp, out, workers=1, progress=False, plots=False, job_fn=standin.instant, code="0123abcd")
    assert {json.loads(f.read_text())["code"] for f in (out / "runs").glob("*.json")} == {"0123abcd"}
    assert len(code_fingerprint()) == 16 and code_fingerprint() != "0123abcd"
    with pytest.raises(CampaignError, match=r"4 finished run\(s\) were made by other code .*0123abcd"):
        run_campaign(camp, out, workers=1, progress=False, plots=False, job_fn=standin.instant)
    assert json.loads((out / "campaign.json").read_text())["code"] == "0123abcd"  # refused: left as it was
    assert main([path, "--out", str(out), "--job", "sitl.campaign.standin:instant", "--json"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--accept-other-code" in err
    assert main([path, "--out", str(out), "--job", "sitl.campaign.standin:instant", "--json",
                 "--accept-other-code"]) == 0
    assert json.loads(capsys.readouterr().out)["resumed"] == 4
    assert main([path, "--out", str(out), "--job", "nowhere:fly"]) == 2
    assert capsys.readouterr().err.startswith("error: --job nowhere:fly: ModuleNotFoundError")


def test_dask_without_workers_is_bounded_and_workers_check_the_code(tmp_path, capsys):
    import logging

    from distributed import LocalCluster

    path = write(tmp_path, 3)
    camp = load_campaign(path)
    with LocalCluster(n_workers=0, processes=True, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        addr = cluster.scheduler_address
        t0 = time.monotonic()
        assert main([path, "--scheduler", addr, "--worker-timeout", "1", "--out", str(tmp_path / "o"),
                     "--job", "sitl.campaign.standin:instant"]) == 2
        assert time.monotonic() - t0 < 30
        err = capsys.readouterr().err
        assert err == f"error: the Dask scheduler {addr} has no worker after 1 s (start one with: dask worker {addr})\n"
        cluster.scale(1)
        cluster.wait_for_workers(1, timeout=60)
        with pytest.raises(CampaignError, match="a Dask worker runs other code"):
            run_campaign(camp, tmp_path / "o2", scheduler=addr, progress=False, plots=False,
                         job_fn=standin.instant, code="ffffffffffffffff")
        got = run_campaign(camp, tmp_path / "o3", scheduler=addr, progress=False, plots=False,
                           job_fn=standin.instant)
    local = run_campaign(camp, tmp_path / "o4", workers=1, progress=False, plots=False, job_fn=standin.instant)
    assert got["runs"] == local["runs"] and got["failures"] == 0


# --------------------------------------------------------------------------- files

def test_result_files_are_readable_by_the_group(tmp_path):
    import numpy as np

    from sitl.campaign import results

    old = os.umask(0o022)
    try:
        mode = results._file_mode()
    finally:
        os.umask(old)
    assert mode == 0o644
    out = tmp_path / "out"
    res_dir = results.ResultsDir(out, load_campaign(write(tmp_path, 2)), code="c0de")
    res_dir.prepare()
    rec = {**standin.instant(next(jobs_for(res_dir.campaign, [0]))),
           "traj": {"t": np.zeros(2), "pos": np.zeros((2, 3)), "ref": np.zeros((2, 3))}}
    res_dir.write(rec)
    res_dir.write_csv([rec])
    for f in (out / "campaign.json", out / "runs" / "0000.json", out / "runs" / "0000.npz", out / "results.csv"):
        assert stat.S_IMODE(f.stat().st_mode) == results._MODE, f
    assert results._MODE & 0o040  # the group may read (the umask of the test run is the usual one)


# --------------------------------------------------------------------------- the campaign file, fuzzed

BASE = {"scenario": '"hover-steps"', "controller": '"nonlinear"', "feedback": '"truth"', "vehicle": '"ingenuity"',
        "runs": "3", "seed": "1", "sampling": '"random"', "description": '"d"'}
WHERE = (*BASE, "set.mass", "d.dist", "d.low", "d.high", "d.relative", "d.whole", "d2", "choice", "same",
         "tn.mean", "tn.std", "tn.low", "grid", "setkey")


def _toml(where: str, value: str) -> str:
    top, disp = dict(BASE), {"dist": '"uniform"', "low": "0.0145", "high": "0.0185", "relative": "false"}
    setv, extra = {"turbulence_intensity": "0.5"}, ""
    whole = None
    if where in top:
        top[where] = value
    elif where == "set.mass":
        setv["mass"] = value
    elif where == "setkey":
        setv[value if value.isidentifier() else json.dumps(value)] = "1.0"
    elif where == "d.whole":
        whole = value
    elif where == "d2":
        extra = f"inertia_xx = {value}\n"
    elif where == "choice":
        extra = f'mass = {{ dist = "choice", values = {value} }}\n'
    elif where == "same":
        extra = f"inertia_yy = {{ same_as = {value} }}\n"
    elif where.startswith("tn."):
        tn = {"mean": "0.0", "std": "0.1", "low": "-0.2", "high": "0.2", where[3:]: value}
        extra = ('inertia_zz = { dist = "truncnormal", relative = true, '
                 + ", ".join(f"{k} = {v}" for k, v in tn.items()) + " }\n")
    elif where == "grid":
        top["sampling"] = '"grid"'
        top.pop("runs")
        whole = f'{{ dist = "choice", values = {value} }}'
    else:
        disp[where[2:]] = value
    text = "".join(f"{k} = {v}\n" for k, v in top.items())
    text += "[set]\n" + "".join(f"{k} = {v}\n" for k, v in setv.items()) + "[dispersions]\n"
    text += f"air_density = {whole}\n" if whole is not None else (
        "air_density = { " + ", ".join(f"{k} = {v}" for k, v in disp.items()) + " }\n")
    return text + extra


def _toml_values():
    from hypothesis import strategies as st

    def flt(x):
        return "nan" if x != x else "inf" if x == math.inf else "-inf" if x == -math.inf else repr(x)

    scalars = st.one_of(
        st.integers(min_value=-2**63, max_value=2**63 - 1).map(str), st.floats().map(flt),
        st.booleans().map(lambda b: "true" if b else "false"),
        st.text(max_size=12).map(lambda t: json.dumps(t, ensure_ascii=False)),
        st.sampled_from(["1979-05-27T07:32:00Z", "07:32:00", "1979-05-27", '"uniform"', '"choice"', '"normal"',
                         '"truncnormal"', '"grid"', '"ekf"', '"mass"', '"air_density"', "0.0", "1e300", "-1e-300"]))
    keys = st.sampled_from(["dist", "low", "high", "mean", "std", "values", "relative", "same_as", "x"])
    return st.recursive(scalars, lambda ch: st.one_of(
        st.lists(ch, max_size=4).map(lambda xs: "[" + ", ".join(xs) + "]"),
        st.dictionaries(keys, ch, max_size=4).map(lambda d: "{ " + ", ".join(f"{k} = {v}" for k, v in d.items())
                                                  + " }")), max_leaves=6)


def test_every_malformed_value_is_one_line_naming_file_line_and_key():
    pytest.importorskip("hypothesis")
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck),
              database=None)
    @given(where=st.sampled_from(WHERE), value=_toml_values())
    def check(where, value):
        text = _toml(where, value)
        try:
            c = parse_campaign(text, "f.toml")
        except CampaignError as exc:
            msg = str(exc)
            assert "\n" not in msg and re.match(r"^f\.toml(:\d+)?: \S.*?: \S", msg), msg
            if "malformed TOML" not in msg:
                assert re.match(r"^f\.toml:\d+: ", msg), (text, msg)  # the line of the bad value
            return
        for i in range(min(c.runs, 3)):  # a file that parses gives drawable, finite values
            assert all(math.isfinite(x) for x in c.values(i).values())

    check()
    # the case, by name
    with pytest.raises(CampaignError, match=r"^f:12: dispersions\.air_density\.dist: unknown distribution \['uniform'\]"):
        parse_campaign(_toml("d.dist", '["uniform"]'), "f")


# --------------------------------------------------------------------------- the tuned-gain cache key

def test_gain_cache_key_follows_allocation_and_hover_model_code(tmp_path, monkeypatch):
    import shutil

    from autopilot.control import tuning_defaults as td

    src = Path(td.__file__).resolve().parent
    ctrl = tmp_path / "autopilot" / "control"
    shutil.copytree(src, ctrl, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(src.parent / "hover_model.py", ctrl.parent / "hover_model.py")
    monkeypatch.setattr(td, "_HERE", ctrl)
    base = td.cache_key("nonlinear", "ingenuity")
    keys = {base}
    for f in (ctrl / "allocation.py", ctrl.parent / "hover_model.py", ctrl / "design" / "loops.py"):
        f.write_text(f.read_text() + "\n# changed\n")
        keys.add(td.cache_key("nonlinear", "ingenuity"))
    assert len(keys) == 4  # each change gives another key: stale gains are never read
