"""One campaign run, as executed in a worker process (local pool or Dask worker).

``fly(job)`` takes a small picklable :class:`RunJob` and returns a plain record (JSON-able, plus a
decimated trajectory as numpy arrays); it never raises for a failure of the flight itself: an exception in
the model is caught and recorded with its reason, an unstable flight keeps its metrics and its reason.
Nothing here depends on the engine, the worker or the order of the runs: a record is a function of the
job alone, which is what makes campaigns reproducible bit for bit across engines.
"""

from __future__ import annotations

import math
import traceback
from dataclasses import dataclass

import numpy as np

NOT_METRICS = frozenset({"scenario", "controller", "vehicle", "feedback", "seed", "stable", "reason", "overrides",
                         "warnings", "plots", "log", "wall_time_s", "_log"})
TRAJ_RATE_HZ = 10.0  # trajectory samples kept per run for the overlay plot


@dataclass(frozen=True)
class RunJob:
    index: int
    seed: int
    values: tuple          # ((name, value SI), ...) drawn for this run, dispersion order
    sets: tuple            # ("NAME=VALUE", ...) passed to run_scenario ([set] + values)
    scenario: str
    controller: str
    vehicle: str
    feedback: str          # "truth" or "ekf"


def flat_metrics(res: dict) -> dict:
    """Every scalar of a scenario result that is a metric, nested dicts flattened as ``key.sub``."""
    out: dict = {}
    for k, v in res.items():
        if k in NOT_METRICS:
            continue
        if isinstance(v, dict):
            for sk, sv in v.items():
                if sv is None or isinstance(sv, bool | int | float):
                    out[f"{k}.{sk}"] = _num(sv)
        elif v is None or isinstance(v, bool | int | float):
            out[k] = _num(v)
    return out


def _num(v):
    if isinstance(v, bool | int) or v is None:
        return v  # bool and int stay what they are (flags, counts)
    return float(v)


def _trajectory(log) -> dict:
    t = np.asarray(log.t)
    if t.size < 2:
        k = 1
    else:
        k = max(1, int(round(1.0 / (TRAJ_RATE_HZ * float(t[1] - t[0])))))
    idx = np.arange(0, t.size, k)
    if t.size and idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)
    return {"t": t[idx].copy(), "pos": np.asarray(log.state)[idx, 0:3].copy(),
            "ref": np.asarray(log.ref)[idx, 0:3].copy()}


def fly(job: RunJob) -> dict:
    """Fly one run; the record: index, seed, values, metrics, stable, error, warnings, wall_time_s, traj."""
    from ..scenarios.run import run_scenario

    rec = {"index": job.index, "seed": job.seed, "values": dict(job.values), "metrics": {}, "stable": False,
           "error": None, "warnings": [], "wall_time_s": None, "engine_failure": False, "traj": None}
    kw = {"feedback": job.feedback} if job.feedback != "truth" else {}
    try:
        res = run_scenario(job.scenario, job.controller, job.vehicle, job.seed, sets=list(job.sets), **kw)
    except Exception as exc:  # noqa: BLE001 - a failing model is a campaign result, recorded with its reason
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" (at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno})" if tb else ""
        rec["error"] = f"{type(exc).__name__}: {exc}{where}".replace("\n", " ")
        return rec
    log = res.get("_log")
    rec["metrics"] = flat_metrics(res)
    rec["stable"] = bool(res.get("stable"))
    rec["warnings"] = list(res.get("warnings") or [])
    w = res.get("wall_time_s")
    rec["wall_time_s"] = float(w) if w is not None and math.isfinite(w) else None
    if not rec["stable"]:
        rec["error"] = f"unstable: {res.get('reason') or 'no reason given'}"
    if log is not None:
        rec["traj"] = _trajectory(log)
    return rec
