"""Engines that fly a campaign's runs: a local process pool, or Dask (a LocalCluster it starts, or a running
scheduler).  Each yields the records of :func:`worker.fly` as the runs finish, in completion order.

The same job gives the same record on any engine: the worker computes a pure function of the job.  A
failure of the engine itself (a worker process that dies) is a record with ``engine_failure`` set and the
reason; such runs are flown again when the campaign is resumed.

Local pool: ``concurrent.futures.ProcessPoolExecutor`` with the *spawn* start method, so workers start
from a fresh interpreter and inherit no state of the parent.  A pool broken by a dying worker is rebuilt
and the unfinished runs are resubmitted (at most ``MAX_ATTEMPTS`` times each).

Dask: ``--scheduler local`` starts ``LocalCluster(n_workers=N, processes=True, threads_per_worker=1)``
bound to 127.0.0.1 with no dashboard, closed (with its processes) when the generator ends however it ends;
an address connects a ``Client`` to an existing scheduler whose workers can import this package.
"""

from __future__ import annotations

import logging
import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

from .spec import CampaignError
from .worker import RunJob, fly

MAX_ATTEMPTS = 2


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@dataclass(frozen=True)
class Engine:
    kind: str              # "local" (process pool), "dask-local" (LocalCluster) or "dask" (an address)
    workers: int
    address: str | None = None

    @classmethod
    def choose(cls, workers: int | None, scheduler: str | None) -> Engine:
        n = default_workers() if workers is None else int(workers)
        if n < 1:
            raise CampaignError(f"--workers must be >= 1, got {n}")
        if scheduler is None:
            return cls("local", n)
        if scheduler == "local":
            return cls("dask-local", n)
        return cls("dask", n, scheduler)

    def describe(self) -> str:
        if self.kind == "local":
            return f"local process pool, {self.workers} worker(s)"
        if self.kind == "dask-local":
            return f"Dask LocalCluster, {self.workers} worker process(es)"
        return f"Dask scheduler {self.address}"

    def run(self, jobs: list[RunJob]) -> Iterator[dict | None]:
        """Records as the runs finish; first a ``None`` once the engine is up (workers started or connected)."""
        if not jobs:
            return iter((None,))
        if self.kind == "local":
            return _local(jobs, self.workers)
        return _dask(jobs, self)


def engine_failure(job: RunJob, reason: str) -> dict:
    return {"index": job.index, "seed": job.seed, "values": dict(job.values), "metrics": {}, "stable": False,
            "error": f"engine: {reason}".replace("\n", " "), "warnings": [], "wall_time_s": None,
            "engine_failure": True, "traj": None}


def _local(jobs: list[RunJob], workers: int) -> Iterator[dict]:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    attempts = {j.index: 0 for j in jobs}
    todo = list(jobs)
    first = True
    while todo:
        pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx)
        try:
            if first:
                first = False
                yield None
            pending = {pool.submit(fly, j): j for j in todo}
            for j in todo:
                attempts[j.index] += 1
            todo = []
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    job = pending.pop(f)
                    try:
                        rec = f.result()
                    except BrokenProcessPool as exc:
                        if attempts[job.index] < MAX_ATTEMPTS:
                            todo.append(job)
                            continue
                        rec = engine_failure(job, f"worker process died ({exc})")
                    except Exception as exc:  # noqa: BLE001 - e.g. a record that does not pickle
                        rec = engine_failure(job, f"{type(exc).__name__}: {exc}")
                    yield rec
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def _dask(jobs: list[RunJob], eng: Engine) -> Iterator[dict]:
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise CampaignError(f"--scheduler needs dask distributed: {exc}") from None
    tag = uuid.uuid4().hex[:8]
    if eng.kind == "dask-local":
        try:
            cluster = LocalCluster(n_workers=eng.workers, processes=True, threads_per_worker=1, host="127.0.0.1",
                                   dashboard_address=None, scheduler_port=0, silence_logs=logging.ERROR)
        except (OSError, RuntimeError, TimeoutError) as exc:
            raise CampaignError(f"cannot start a Dask LocalCluster: {exc}") from None
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
    else:
        cluster = None
        try:
            client = Client(eng.address, timeout="5s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise CampaignError(f"cannot connect to the Dask scheduler {eng.address}: {exc}") from None
    futs: dict = {}
    try:
        yield None
        futs = {client.submit(fly, j, key=f"mars-sitl-run-{tag}-{j.index}", pure=False): j for j in jobs}
        for f in as_completed(list(futs)):
            job = futs.pop(f)
            try:
                rec = f.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: recorded, never fatal
                rec = engine_failure(job, f"{type(exc).__name__}: {exc}")
            f.release()
            yield rec
    finally:
        try:
            client.cancel(list(futs))
        except Exception:  # noqa: BLE001, S110 - best effort on the way out
            pass
        client.close()
        if cluster is not None:
            cluster.close()
