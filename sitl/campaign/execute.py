"""Engines that fly a campaign's runs: a local process pool, or Dask (a LocalCluster it starts, or a running
scheduler).  Each yields the records of the job function (:func:`worker.fly` unless told otherwise) as the
runs finish, in completion order.

The same job gives the same record on any engine: the worker computes a pure function of the job.

Submission is a sliding window: at most ``WINDOW_PER_WORKER`` runs per worker are submitted and not yet
collected, the jobs are drawn lazily from the iterable given (so a million-run campaign starts at once and
the parent's memory and CPU per run do not grow with the queue), and each completion is taken in O(1) (a
done-callback queue for the local pool, ``distributed.as_completed`` for Dask).

Local pool: ``concurrent.futures.ProcessPoolExecutor`` with the *spawn* start method, so workers start
from a fresh interpreter and inherit no state of the parent.  Each worker announces the run it starts; when
a worker process dies the pool breaks, and only the runs that were *running* are suspects (charged an
attempt); the runs merely queued are resubmitted uncharged.  The suspects are then flown again one by one,
each alone in a one-worker pool: an innocent one finishes, the guilty one breaks its pool again and is
recorded as failed (its reason, seed and values), not flown again on resume.  Workers ignore SIGINT (a
terminal's Ctrl-C signals the whole process group; the parent decides) and die with the parent
(``PR_SET_PDEATHSIG``, else a watchdog thread), so a ``kill -9`` of the campaign leaves no process behind.

Dask: ``--scheduler local`` starts ``LocalCluster(n_workers=N, processes=True, threads_per_worker=1)``
bound to 127.0.0.1 with no dashboard, closed (with its processes) when the generator ends however it ends;
an address connects a ``Client`` to an existing scheduler whose workers can import this package, waiting at
most ``worker_wait_s`` for a worker.  Every Dask worker checks the code fingerprint of the campaign against
its own before flying (a mismatch ends the campaign with a one-line error).

Stopping (Ctrl-C, see :class:`Stop`): a soft stop submits nothing more and lets the runs in flight finish
(their records are yielded); on the local pool the runs submitted but not started are cancelled (those
already handed to a worker skip, told by an Event), on Dask the submitted ones (a window) finish too.  A
hard stop abandons the runs in flight (local workers terminated, Dask futures cancelled).  Runs cancelled
or abandoned are listed in ``Stop.not_run``; none that finished is ever dropped.
"""

from __future__ import annotations

import logging
import os
import queue
import signal
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

from .spec import CampaignError
from .worker import RunJob, fly

MAX_ATTEMPTS = 2          # a run that was running when a worker died this many times is recorded as failed
WINDOW_PER_WORKER = 4     # runs submitted and not yet collected, per worker
WORKER_WAIT_S = 30.0      # how long a scheduler address may have no worker before the campaign gives up
POLL_S = 0.2              # how often a waiting parent looks at the stop flags


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class Stop:
    """Stop requests from the parent (Ctrl-C): ``soft`` (finish the runs in flight, start no more), then
    ``hard`` (abandon the runs in flight).  The engine lists in ``not_run`` the runs it cancelled or
    abandoned after being submitted (runs never submitted are simply not flown)."""

    def __init__(self) -> None:
        self.soft = False
        self.hard = False
        self.not_run: list[int] = []


@dataclass(frozen=True)
class Engine:
    kind: str              # "local" (process pool), "dask-local" (LocalCluster) or "dask" (an address)
    workers: int
    address: str | None = None
    worker_wait_s: float = WORKER_WAIT_S
    window: int | None = field(default=None, compare=False)  # in-flight runs (default WINDOW_PER_WORKER each)

    @classmethod
    def choose(cls, workers: int | None, scheduler: str | None, worker_wait_s: float = WORKER_WAIT_S) -> Engine:
        n = default_workers() if workers is None else int(workers)
        if n < 1:
            raise CampaignError(f"--workers must be >= 1, got {n}")
        if not worker_wait_s > 0:
            raise CampaignError(f"--worker-timeout must be > 0, got {worker_wait_s:g}")
        if scheduler is None:
            return cls("local", n)
        if scheduler == "local":
            return cls("dask-local", n)
        return cls("dask", n, scheduler, float(worker_wait_s))

    def describe(self) -> str:
        if self.kind == "local":
            return f"local process pool, {self.workers} worker(s)"
        if self.kind == "dask-local":
            return f"Dask LocalCluster, {self.workers} worker process(es)"
        return f"Dask scheduler {self.address}"

    def run(self, jobs: Iterable[RunJob], fn: Callable = fly, stop: Stop | None = None,
            code: str | None = None) -> Iterator[dict | None]:
        """Records as the runs finish; first a ``None`` once the engine is up (workers started or connected).

        ``fn``: the job function (picklable: a module-level function or a partial of one); ``code``: the
        code fingerprint Dask workers must have (None: not checked)."""
        it = iter(jobs)
        first = next(it, None)
        if first is None:
            return iter((None,))
        it = _chain(first, it)
        stop = stop if stop is not None else Stop()
        if self.kind == "local":
            return _local(it, self.workers, fn, stop, self.window)
        return _dask(it, self, fn, stop, code)


def _chain(first, rest):
    yield first
    yield from rest


def engine_failure(job: RunJob, reason: str) -> dict:
    return {"index": job.index, "seed": job.seed, "values": dict(job.values), "metrics": {}, "stable": False,
            "error": f"engine: {reason}".replace("\n", " "), "warnings": [], "wall_time_s": None,
            "engine_failure": True, "traj": None}


# ------------------------------------------------------------------------------------- local pool workers

_STARTED = None   # in a worker: the queue on which it announces each run it starts
_STOPPING = None  # in a worker: set by the parent on a soft stop (runs handed over but not started skip)
NOT_RUN = "_not_run"


def _die_with_parent(parent_pid: int) -> None:
    """End this worker when the campaign process dies, however it dies (kill -9 included)."""
    armed = False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        armed = libc.prctl(1, int(signal.SIGKILL), 0, 0, 0) == 0  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        armed = False
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    if not armed:  # pragma: no cover - not Linux: poll instead
        def watch():
            while os.getppid() == parent_pid:
                time.sleep(0.5)
            os._exit(1)
        threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _worker_init(started, stopping, parent_pid: int) -> None:
    global _STARTED, _STOPPING
    _STARTED, _STOPPING = started, stopping
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the parent decides
    if hasattr(signal, "pthread_sigmask"):  # blocked from the fork (see _sigint_blocked) until ignored
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _die_with_parent(parent_pid)


class _sigint_blocked:
    """SIGINT blocked in this thread (it stays pending, never lost; another thread of the parent takes it
    meanwhile): a worker forked now inherits the mask, so a Ctrl-C while it is still importing cannot kill
    it before its initializer ignores SIGINT."""

    def __enter__(self):
        self.old = (signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                    if hasattr(signal, "pthread_sigmask") else None)

    def __exit__(self, *exc):
        if self.old is not None and signal.SIGINT not in self.old:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


def _call(fn: Callable, job: RunJob):
    if _STOPPING is not None and _STOPPING.is_set():
        return {NOT_RUN: job.index}
    if _STARTED is not None:
        _STARTED.put((job.index, os.getpid()))
    return fn(job)


class _Pool:
    """A process pool with a start-announcement queue and a completion queue (futures in done order)."""

    def __init__(self, ctx, workers: int, done: queue.SimpleQueue):
        from concurrent.futures import ProcessPoolExecutor

        self.started = ctx.SimpleQueue()
        self.stopping = ctx.Event()
        self.done = done
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                      initargs=(self.started, self.stopping, os.getpid()))

    def submit(self, fn, job):
        with _sigint_blocked():  # a submit may spawn a worker
            f = self.ex.submit(_call, fn, job)
        f.add_done_callback(self.done.put)
        return f

    def announcements(self) -> list[tuple[int, int]]:
        out = []
        try:
            while not self.started.empty():
                out.append(self.started.get())
        except (OSError, EOFError):  # the pipe of a pool being torn down
            pass
        return out

    def process(self, pid: int | None):
        procs = getattr(self.ex, "_processes", None) or {}  # CPython's pool keeps {pid: Process}
        return procs.get(pid) if pid is not None else None

    def kill(self) -> None:
        """Terminate the workers now (their runs are abandoned)."""
        for p in list((getattr(self.ex, "_processes", None) or {}).values()):
            try:
                p.terminate()
            except (OSError, ValueError, AttributeError):
                pass

    def close(self, kill: bool = False) -> None:
        if kill:
            self.kill()
        self.ex.shutdown(wait=True, cancel_futures=True)
        try:
            self.started.close()
        except (OSError, AttributeError):
            pass


def _exitcode(proc):
    try:
        return proc.exitcode if proc is not None else None
    except (ValueError, OSError):
        return None


def _died(code) -> str:
    if code is None:
        return "worker process died"
    if code < 0:
        try:
            return f"worker process killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"worker process killed by signal {-code}"
    return f"worker process exited with status {code}"


def _wait(done: queue.SimpleQueue, stop: Stop):
    """The next completed future, or None when a hard stop arrives first."""
    while True:
        if stop.hard:
            stop.soft = True
            return None
        try:
            return done.get(timeout=POLL_S)
        except queue.Empty:
            continue


def _local(jobs: Iterator[RunJob], workers: int, fn: Callable, stop: Stop, window: int | None) -> Iterator[dict]:
    import multiprocessing
    from concurrent.futures import wait as wait_futures
    from concurrent.futures.process import BrokenProcessPool

    ctx = multiprocessing.get_context("spawn")
    window = max(1, window or WINDOW_PER_WORKER * workers)
    done: queue.SimpleQueue = queue.SimpleQueue()
    retry: deque[RunJob] = deque()     # queued (not running) when a pool broke: submitted again, uncharged
    suspects: deque[RunJob] = deque()  # running when a pool broke: flown again alone
    attempts: dict[int, int] = {}      # index -> pool breaks it was running in
    pool: _Pool | None = None
    solo: _Pool | None = None
    live: dict = {}                    # future -> job, submitted and not collected
    started: dict[int, int] = {}       # index -> worker pid, of the live runs that have started
    by_index: dict[int, object] = {}   # index -> its live future
    clean = False

    def note_started(p: _Pool):
        for idx, pid in p.announcements():
            if idx in by_index:
                started[idx] = pid

    def give_up(job: RunJob, why: str) -> dict:
        n = attempts.get(job.index, 0)
        return {**engine_failure(job, f"{why} while running this run ({n} time(s), the last alone in its "
                                      f"pool)"), "engine_failure": False, "worker_died": True}

    try:
        yield None
        while True:
            # ---- the suspects of a broken pool, one at a time, each alone in a one-worker pool
            while suspects and not stop.soft:
                job = suspects.popleft()
                if solo is None:
                    solo = _Pool(ctx, 1, done)
                f = solo.submit(fn, job)
                by_index[job.index] = f
                while True:
                    got = _wait(done, stop)
                    if got is None:  # hard stop: abandon it
                        stop.not_run.append(job.index)
                        solo.close(kill=True)
                        solo = None
                        break
                    if got is f:
                        break
                if got is None:
                    by_index.pop(job.index, None)
                    break
                by_index.pop(job.index, None)
                exc = f.exception()
                if exc is None:
                    solo.announcements()  # (drained: the pipe must never fill)
                    yield f.result()
                elif isinstance(exc, BrokenProcessPool):
                    proc = solo.process(dict(solo.announcements()).get(job.index))
                    attempts[job.index] = attempts.get(job.index, 0) + 1
                    solo.close()  # joins its process: the exit status is known after this
                    solo = None
                    why = _died(_exitcode(proc))
                    if attempts[job.index] >= MAX_ATTEMPTS:
                        yield give_up(job, why)
                    else:
                        suspects.appendleft(job)
                else:
                    yield engine_failure(job, f"{type(exc).__name__}: {exc}")
            if stop.soft:
                stop.not_run.extend(j.index for j in suspects)
                suspects.clear()
            if solo is not None and not suspects:
                solo.close()
                solo = None
            # ---- fill the window
            while not stop.soft and len(live) < window:
                job = retry.popleft() if retry else next(jobs, None)
                if job is None:
                    break
                if pool is None:
                    pool = _Pool(ctx, workers, done)
                try:
                    f = pool.submit(fn, job)
                except BrokenProcessPool:  # broken before we heard: its futures will tell; this one never ran
                    retry.appendleft(job)
                    break
                live[f] = job
                by_index[job.index] = f
            if not live:
                if stop.soft:
                    stop.not_run.extend(j.index for j in retry)
                    retry.clear()
                if suspects and not stop.soft:
                    continue
                break
            if stop.soft:  # nothing more starts: cancel what has not (a cancelled future completes now)
                if pool is not None:
                    pool.stopping.set()  # and the runs already handed to a worker skip
                for f in list(live):
                    f.cancel()
            # ---- the next completion
            f = _wait(done, stop)
            if f is None:  # hard stop: the runs in flight are abandoned
                stop.not_run.extend(j.index for j in live.values())
                live.clear()
                by_index.clear()
                if pool is not None:
                    pool.close(kill=True)
                    pool = None
                break
            job = live.pop(f, None)
            if job is None:
                continue  # a future of a pool already torn down
            if pool is not None:
                note_started(pool)
            if f.cancelled():
                by_index.pop(job.index, None)
                started.pop(job.index, None)
                stop.not_run.append(job.index)
                continue
            exc = f.exception()
            if exc is None:
                by_index.pop(job.index, None)
                started.pop(job.index, None)
                rec = f.result()
                if isinstance(rec, dict) and NOT_RUN in rec:
                    stop.not_run.append(job.index)
                    continue
                yield rec
                continue
            if not isinstance(exc, BrokenProcessPool):
                by_index.pop(job.index, None)
                started.pop(job.index, None)
                yield engine_failure(job, f"{type(exc).__name__}: {exc}")
                continue
            # ---- the pool broke: every live future is completed by the pool shortly
            live[f] = job
            wait_futures(list(live), timeout=60.0)
            note_started(pool)
            broken, finished = [], []
            for g, j in live.items():
                if g.done() and not g.cancelled() and g.exception() is None:
                    finished.append(g)
                else:
                    broken.append(j)
            running = [j for j in broken if j.index in started]
            if not running:  # no announcement got through: every unfinished run is a suspect
                running = broken
            ids = {j.index for j in running}
            for j in running:
                attempts[j.index] = attempts.get(j.index, 0) + 1
            innocent = [j for j in broken if j.index not in ids]
            retry.extendleft(reversed(innocent))  # first in line, in their order
            suspects.extend(running)
            for g in finished:
                j = live[g]
                rec = g.result()
                by_index.pop(j.index, None)
                if isinstance(rec, dict) and NOT_RUN in rec:
                    stop.not_run.append(j.index)
                    continue
                yield rec
            live.clear()
            by_index.clear()
            started.clear()
            pool.close()
            pool = None
        clean = True
    finally:
        for p in (pool, solo):
            if p is not None:
                p.close(kill=not clean)


# ------------------------------------------------------------------------------------------- Dask

def run_checked(fn: Callable, job: RunJob, code: str | None):
    """On a Dask worker: fly ``job`` unless this worker's code differs from the campaign's."""
    if code is not None:
        from .fingerprint import code_fingerprint

        mine = code_fingerprint()
        if mine != code:
            return {"index": job.index, "code_mismatch": mine}
    return fn(job)


def _dask(jobs: Iterator[RunJob], eng: Engine, fn: Callable, stop: Stop, code: str | None) -> Iterator[dict]:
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
    live: dict = {}
    try:
        if eng.kind == "dask":
            try:
                client.wait_for_workers(1, timeout=eng.worker_wait_s)
            except TimeoutError:
                raise CampaignError(f"the Dask scheduler {eng.address} has no worker after {eng.worker_wait_s:g} s "
                                    f"(start one with: dask worker {eng.address})") from None
        threads = sum(client.nthreads().values()) or eng.workers
        window = max(1, eng.window or WINDOW_PER_WORKER * threads)
        ac = as_completed()
        yield None
        while True:
            while not stop.soft and len(live) < window:
                job = next(jobs, None)
                if job is None:
                    break
                f = client.submit(run_checked, fn, job, code, key=f"mars-sitl-run-{tag}-{job.index}", pure=False)
                live[f] = job
                ac.add(f)
            if not live:
                break
            if stop.hard:
                stop.not_run.extend(j.index for j in live.values())
                break
            batch = ac.next_batch(block=False) if ac.has_ready() else []
            if not batch:
                time.sleep(0.01)
                continue
            for f in batch:
                job = live.pop(f)
                try:
                    rec = f.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: recorded, never fatal
                    rec = engine_failure(job, f"{type(exc).__name__}: {exc}")
                f.release()
                if "code_mismatch" in rec:
                    raise CampaignError(f"a Dask worker runs other code (code fingerprint {rec['code_mismatch']}, "
                                        f"the campaign's {code}): give the workers the same sources")
                yield rec
    finally:
        try:
            client.cancel(list(live))
        except Exception:  # noqa: BLE001, S110 - best effort on the way out
            pass
        client.close()
        if cluster is not None:
            cluster.close()
