"""``mars-sitl``: the built-in hover check end to end (exit 0 once landed, a tlog mavlogdump reads), bad flags
(one line, exit 2), SIGTERM stops both processes and frees the ports.  Each process test leases a free
instance (``proc_helpers.lease_instance``) and runs ``mars-sitl`` in a session of its own: "both processes
stopped" is judged on that process group (what the test created), never on other processes' command lines."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from proc_helpers import group_pids, lease_instance, reap_group, run_in_group, stop_process

from sitl.launch import port_free, release_instance

REPO = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")


@pytest.fixture
def instance():
    n = lease_instance()
    yield n
    release_instance(n)


def test_check_hover_lands_and_writes_a_tlog(tmp_path, instance):
    inst = instance
    r, left = run_in_group([sys.executable, "-m", "sitl.cli", "--speedup", "0", "--check", "hover", "--log",
                            str(tmp_path), "--instance", str(inst)], 240, cwd=REPO, env=ENV)
    assert r.returncode == 0, r.stderr
    assert not left, f"mars-sitl exited but left {left} running"
    err = r.stderr
    assert "check hover passed: landed" in err
    assert "feedback ekf" in err                                 # the default: the vehicle flies its filter
    assert "compiled after the start-up warm-up" not in err     # take-off to landing: nothing compiled in flight
    assert f"tcp:127.0.0.1:{4560 + inst}" in err and f"sysid {1 + inst}" in err
    tlog = tmp_path / "flight.tlog"
    assert tlog.stat().st_size > 100_000
    # pymavlink's mavlogdump reads it: truth, sensors, commands
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"), "--types",
                           "ODOMETRY,HIL_SENSOR,HIL_ACTUATOR_CONTROLS,DISTANCE_SENSOR,HIL_OPTICAL_FLOW", str(tlog)],
                          capture_output=True, text=True, timeout=300, cwd=REPO, env=ENV)
    lines = dump.stdout.splitlines()
    kinds = {ln.split(": ", 1)[1].split(" ", 1)[0] for ln in lines if ": " in ln}
    assert {"ODOMETRY", "HIL_SENSOR", "HIL_ACTUATOR_CONTROLS", "DISTANCE_SENSOR", "HIL_OPTICAL_FLOW"} <= kinds
    n_sensor = sum(" HIL_SENSOR " in ln for ln in lines)
    assert n_sensor > 30 * 500          # the whole flight (> 30 s at 500 Hz)
    assert port_free(4560 + inst)


@pytest.mark.parametrize("flag,value", [("--speedup", "-1"), ("--wind", "1,2,3,4"), ("--home", "north"),
                                        ("--gust", "10,0,5"), ("--controller", "pid"), ("--feedback", "gps"),
                                        ("--instance", "-3"), ("--set", "mass=-1"), ("--check", "loop"),
                                        ("--out", "udp:10.0.0.1:14550"), ("--speedup", "fast")])
def test_bad_flag_is_one_line_exit_2(flag, value, capsys):
    from sitl.cli import main

    try:
        code = main([flag, value])
    except SystemExit as exc:       # argparse type errors exit from inside the parser
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error:"), err


def test_bad_flag_from_the_command_line():
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "--wind", "x,y"], cwd=REPO, env=ENV,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--wind" in r.stderr


def test_help_lists_every_flag_with_defaults():
    from sitl.launch import build_parser

    text = build_parser().format_help()
    for flag in ("--speedup", "--controller", "--vehicle", "--home", "--wind", "--gust", "--seed", "--instance",
                 "--out", "--log", "--check", "--feedback", "--set", "--duration"):
        assert flag in text
    assert "default: 1.0" in text and "18.4447,77.4508" in text


@pytest.mark.slow
def test_sigterm_stops_both_processes_and_frees_the_ports(instance):
    inst = instance
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "--speedup", "1", "--instance", str(inst)], cwd=REPO,
                         env=ENV, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        # the launcher and its two children (sitl.hil, autopilot), all in the group it leads
        while port_free(4560 + inst) or len(group_pids(p.pid)) < 3:
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.2)
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=15)
        deadline = time.monotonic() + 5
        while group_pids(p.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not group_pids(p.pid)
        assert port_free(4560 + inst)
    finally:
        stop_process(p, ((signal.SIGKILL, 5.0),))
        reap_group(p.pid, grace_s=0.0)
