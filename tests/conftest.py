import os
import shutil
import tempfile

import pytest

from sitl import params

# Caches and files written by the code under test live in one temporary directory per pytest session, never in
# the user's: the tuned-gain cache (``MARS_HELI_CACHE_DIR``; one directory for the session, so the tuning runs
# once per run, not once per test; the child processes the tests start inherit it).  Set at import, before
# any test module (e2e_helpers copies the environment for its children when it is imported).  numba's
# kernel cache stays where it is: it is keyed by the source and the machine.
_SESSION_DIR = tempfile.mkdtemp(prefix="mars-heli-tests-")
os.environ["MARS_HELI_CACHE_DIR"] = os.path.join(_SESSION_DIR, "cache")


def pytest_unconfigure(config):
    shutil.rmtree(_SESSION_DIR, ignore_errors=True)


@pytest.fixture(scope="session")
def flight():
    return params.load("ingenuity")


@pytest.fixture(scope="session")
def trimmed(flight):
    from sitl.analysis.trim import trim_hover

    v, e = flight
    return trim_hover(v, e)
