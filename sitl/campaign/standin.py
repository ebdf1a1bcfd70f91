"""Stand-in job functions for tests and benchmarks of the campaign engine: they take a
:class:`~sitl.campaign.worker.RunJob` and return a record of the same shape as :func:`worker.fly`, without
flying anything.  Pass one as ``run_campaign(..., job_fn=...)`` or ``--job sitl.campaign.standin:NAME``.

``instant``: a record at once (metric ``x`` = the sum of the drawn values).
``nap``: the same after sleeping ``$MARS_STANDIN_SLEEP_S`` seconds (default 0.05); if the run's index is
in ``$MARS_STANDIN_DIE_AT`` (comma-separated), the worker process dies (``os._exit(3)``) instead -- a run
that breaks its pool.  With ``$MARS_STANDIN_LOG`` set, each start appends the run's index to that file
(one line, ``O_APPEND``), so a test can count the flights of each run.  The environment is read in the
worker (spawned workers inherit it).
"""

from __future__ import annotations

import os
import time


def _record(job) -> dict:
    values = dict(job.values)
    return {"index": job.index, "seed": job.seed, "values": values,
            "metrics": {"x": float(sum(values.values())), "seed_mod": job.seed % 1000},
            "stable": True, "error": None, "warnings": [], "wall_time_s": 0.0, "engine_failure": False,
            "traj": None}


def instant(job) -> dict:
    return _record(job)


def die_at() -> set[int]:
    raw = os.environ.get("MARS_STANDIN_DIE_AT", "")
    return {int(x) for x in raw.split(",") if x.strip()}


def _log_start(index: int) -> None:
    path = os.environ.get("MARS_STANDIN_LOG")
    if path:
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f"{index}\n".encode())
        finally:
            os.close(fd)


def nap(job) -> dict:
    _log_start(job.index)
    if job.index in die_at():
        os._exit(3)
    time.sleep(float(os.environ.get("MARS_STANDIN_SLEEP_S", "0.05")))
    return _record(job)
