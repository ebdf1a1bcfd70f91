"""``mars-sitl``: the built-in hover check end to end (exit 0 once landed, a tlog mavlogdump reads), bad flags
(one line, exit 2), SIGTERM stops both processes and frees the ports.  Each process test takes a free
instance (``sitl.launch.free_instance``)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.launch import free_instance

REPO = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")


def _mars_sitl(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "sitl.cli", *args], cwd=REPO, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def _port_free(port):
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _our_children(instance):
    """Live processes of ours (sitl.hil / autopilot) for this instance, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if (b"sitl.hil" in cmd or b"autopilot" in cmd) and b"--instance" in cmd:
            i = cmd.index(b"--instance")
            if i + 1 < len(cmd) and cmd[i + 1] == str(instance).encode():
                out.append(int(d.name))
    return out


def test_check_hover_lands_and_writes_a_tlog(tmp_path):
    inst = free_instance()
    p = _mars_sitl(["--speedup", "0", "--check", "hover", "--log", str(tmp_path), "--instance", str(inst)])
    try:
        out, err = p.communicate(timeout=240)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "check hover passed: landed" in err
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
    assert _port_free(4560 + inst) and not _our_children(inst)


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
def test_sigterm_stops_both_processes_and_frees_the_ports():
    inst = free_instance()
    p = _mars_sitl(["--speedup", "1", "--instance", str(inst)])
    try:
        deadline = time.monotonic() + 60
        while _port_free(4560 + inst) or len(_our_children(inst)) < 2:
            assert time.monotonic() < deadline and p.poll() is None
            time.sleep(0.2)
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=15)
        deadline = time.monotonic() + 5
        while _our_children(inst) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _our_children(inst)
        assert _port_free(4560 + inst)
    finally:
        if p.poll() is None:
            p.kill()
        for pid in _our_children(inst):
            os.kill(pid, signal.SIGKILL)
