import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from sitl import params

# Caches and files written by the code under test live in one temporary directory per pytest session, never in
# the user's: the tuned-gain cache (``MARS_HELI_CACHE_DIR``; one directory for the session, so the tuning runs
# once per run, not once per test; the child processes the tests start inherit it).  Set at import, before
# any test module (e2e_helpers copies the environment for its children when it is imported).  numba's
# kernel cache stays where it is: it is keyed by the source and the machine.
_SESSION_DIR = tempfile.mkdtemp(prefix="mars-heli-tests-")
os.environ["MARS_HELI_CACHE_DIR"] = os.path.join(_SESSION_DIR, "cache")

# Warm-up in the background (``MARS_HELI_TEST_WARMUP=0`` turns it off): the session's gain tunings and every
# numba kernel a flight reaches (``autopilot.warmup``, all processes), in a child process of its own on the
# core the test process leaves idle, so the tests find both caches filled instead of each paying its first
# tuning or compile (tens of seconds on a fresh clone) on the critical path.  It only fills caches: a test
# that runs first computes the same entry itself; the results are the same either way (content-keyed).
_WARMUP = """
from autopilot.control.tuning_defaults import default_gains
for c in ("nonlinear", "baseline"):
    default_gains(c, "ingenuity")
import sitl.warmup  # registers the plant-side drills
from autopilot import warmup
warmup.warm_up("inprocess")
for c in ("nonlinear", "baseline"):
    default_gains(c, "demonstrator")
"""
_warmup: subprocess.Popen | None = None


def pytest_configure(config):
    global _warmup
    if os.environ.get("MARS_HELI_TEST_WARMUP", "1") == "0" or config.option.collectonly:
        return
    repo = Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    _warmup = subprocess.Popen([sys.executable, "-c", _WARMUP], cwd=repo, env=env, stdin=subprocess.DEVNULL,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)


def pytest_unconfigure(config):
    if _warmup is not None:
        if _warmup.poll() is None:           # the session ended first: stop it (its own group, by its pid)
            try:
                os.killpg(_warmup.pid, signal.SIGKILL)
            except OSError:
                pass
        _warmup.wait(timeout=10)
    shutil.rmtree(_SESSION_DIR, ignore_errors=True)


@pytest.fixture(scope="session")
def flight():
    return params.load("ingenuity")


@pytest.fixture(scope="session")
def trimmed(flight):
    from sitl.analysis.trim import trim_hover

    v, e = flight
    return trim_hover(v, e)
