"""Default gains of each vehicle: the tuning of ``design/tuning.py`` applied to the shipped hover models.

The loops are shaped on the 13-state design model (``<vehicle>_hover_flapping.json``, which matches the
plant) with the allocation of the 9-state controller model (``<vehicle>_hover.json``); see
``design/tuning.py`` for why.  The model files and the specs in ``tuning.py`` are the data the gains come
from: the gains are computed, never pasted in.

The tuning is deterministic but costs several seconds (python-control, root finding), which every process
start would pay (each autopilot process, each campaign worker, each test).  So the result is cached on
disk, like numba's compiled kernels: the cache key is a hash of everything the result depends on (both
model files, the source of the tuning and loop-assembly modules, the gain and PID definitions, the
allocation and hover-model code they use, and the
versions of numpy, scipy and python-control), so a changed model, spec or library retunes.  The cache lives
in ``$MARS_HELI_CACHE_DIR`` (default ``$XDG_CACHE_HOME/mars-heli-sitl``, else ``~/.cache/mars-heli-sitl``);
a missing, unreadable or corrupt entry is recomputed and rewritten (atomically: parallel workers may race).
``MARS_HELI_CACHE_DIR=off`` disables it.  ``tests/test_gain_cache.py`` checks a cached result equals a
fresh tuning, field for field.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from functools import cache
from importlib import metadata
from pathlib import Path

from ..hover_model import HoverModel, shipped_path
from .gains import BaselineGains, NonlinearGains

CACHE_VERSION = 1
_HERE = Path(__file__).resolve().parent
# the modules whose code decides the tuned numbers (the loops use the allocation and the hover model's code)
_SOURCES = ("design/tuning.py", "design/loops.py", "gains.py", "pid.py", "tuning_defaults.py", "allocation.py",
            "../hover_model.py")


def cache_dir() -> Path | None:
    """Where tuned gains are cached (None: caching off)."""
    env = os.environ.get("MARS_HELI_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("off", "0", "") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mars-heli-sitl"


def cache_key(controller: str, vehicle: str) -> str:
    h = hashlib.sha256()
    h.update(f"v{CACHE_VERSION}|{controller}|{vehicle}|".encode())
    for dist in ("numpy", "scipy", "control"):   # metadata, not an import: python-control takes seconds to load
        try:
            h.update(f"{dist} {metadata.version(dist)}|".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{dist} ?|".encode())
    for path in (shipped_path(vehicle), shipped_path(vehicle, flapping=True), *(_HERE / s for s in _SOURCES)):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:32]


def _tune(controller: str, vehicle: str):
    from .design.tuning import tune_baseline, tune_nonlinear

    tune = tune_baseline if controller == "baseline" else tune_nonlinear
    return tune(HoverModel.load(vehicle), design=HoverModel.load(vehicle, flapping=True))


def cached_tuning(controller: str, vehicle: str):
    """The tuned gains, from the disk cache when its key matches, else tuned now (and cached)."""
    want = BaselineGains if controller == "baseline" else NonlinearGains
    d = cache_dir()
    if d is None:
        return _tune(controller, vehicle)
    path = d / f"gains-{controller}-{vehicle}-{cache_key(controller, vehicle)}.pickle"
    try:
        with open(path, "rb") as fh:
            gains = pickle.load(fh)   # our own cache file, written below
        if type(gains) is want:
            return gains
    except Exception:  # noqa: BLE001 - a missing or corrupt cache entry is recomputed, whatever went wrong
        pass
    gains = _tune(controller, vehicle)
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".gains-", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(gains, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except OSError:
        pass                          # a read-only or full disk only costs the next start the tuning again
    return gains


@cache
def baseline_gains(vehicle: str = "ingenuity") -> BaselineGains:
    return cached_tuning("baseline", vehicle)


def default_gains(controller: str, vehicle: str = "ingenuity"):
    """The tuned gains of a controller (by name) for a vehicle."""
    return baseline_gains(vehicle) if controller == "baseline" else nonlinear_gains(vehicle)


@cache
def nonlinear_gains(vehicle: str = "ingenuity") -> NonlinearGains:
    return cached_tuning("nonlinear", vehicle)
