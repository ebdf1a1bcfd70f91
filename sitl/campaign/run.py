"""Run a campaign: the jobs not yet done, on the chosen engine; each record stored as it arrives; then the
table, the summary and the plots.

Ctrl-C (SIGINT, when run from the main thread): the first asks the engine to start nothing more and to
finish the runs in flight, which are stored like any other; a second abandons the runs still in flight
(listed in summary.json as not run; they fly on resume); a third raises KeyboardInterrupt at once.  In
every case the finished runs are on disk, with the table and the summary, before KeyboardInterrupt is
raised to the caller."""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from .execute import Engine, Stop
from .fingerprint import fingerprint_of, source_root
from .progress import Progress
from .results import ResultsDir, is_failure, summarize, target_report
from .spec import Campaign, CampaignError
from .worker import RunJob, fly


def job_for(campaign: Campaign, i: int) -> RunJob:
    values = campaign.values(i)
    return RunJob(i, campaign.run_seed(i), tuple(values.items()), tuple(campaign.sets(values)),
                  campaign.scenario, campaign.controller, campaign.vehicle, campaign.feedback)


def jobs_for(campaign: Campaign, indices: Iterable[int]) -> Iterator[RunJob]:
    """The jobs of these runs, built one at a time as the engine asks for them."""
    for i in indices:
        yield job_for(campaign, i)


class _CtrlC:
    """SIGINT -> soft stop, then hard stop, then KeyboardInterrupt (main thread only; else a no-op)."""

    def __init__(self, stop: Stop, stream=None):
        self.stop, self.stream = stop, stream
        self.prev = None
        self.active = threading.current_thread() is threading.main_thread()

    def __enter__(self):
        if self.active:
            self.prev = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        if self.active:
            signal.signal(signal.SIGINT, self.prev)

    def _handle(self, signum, frame):
        s = self.stop
        if not s.soft:
            s.soft = True
            msg = "finishing the runs in flight (Ctrl-C again to abandon them)"
        elif not s.hard:
            s.hard = True
            msg = "abandoning the runs in flight"
        else:
            raise KeyboardInterrupt
        stream = self.stream or sys.stderr
        stream.write(f"\ninterrupt: {msg}\n")
        stream.flush()


def public_run(rec: dict) -> dict:
    """A run as ``--json`` prints it."""
    return {"index": rec["index"], "seed": rec["seed"], "values": rec["values"], "metrics": rec["metrics"],
            "stable": rec["stable"], "error": rec["error"]}


def run_campaign(campaign: Campaign, out_dir: str | Path, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = True, plots: bool = True,
                 engine: Engine | None = None, indices=None, job_fn: Callable = fly,
                 accept_other_code: bool = False, code: str | None = None) -> dict:
    """Fly ``campaign`` into ``out_dir`` (resuming what is there) and return the result::

        {"runs": [{index, seed, values, metrics, stable, error}], "summary": {metric: {p50, p95, max}},
         "failures": int, "resumed": int, "wall_time_s": float}

    plus, under ``"_info"``, the paths written, the engine and the target report (not part of --json).
    ``indices``: fly (and report) only these runs of the campaign (default: all); the others are left for
    a later call on the same directory.  ``KeyboardInterrupt`` leaves every finished run on disk (the table
    and summary are written too).  ``job_fn``: the function flying one run (a stand-in for tests and
    benchmarks, see standin.py); ``code``: the code fingerprint to record and check (default: this
    code's); ``accept_other_code``: resume from records made by other code too.
    """
    t0 = time.monotonic()
    eng = engine or Engine.choose(workers, scheduler)
    wanted = range(campaign.runs) if indices is None else sorted(set(indices))
    for i in wanted if indices is not None else ():
        if not 0 <= i < campaign.runs:
            raise CampaignError(f"run index {i} is outside the campaign's {campaign.runs} runs")
    code = code or fingerprint_of(source_root())  # now: the sources this campaign's workers will import
    store = ResultsDir(out_dir, campaign, code=code, accept_other_code=accept_other_code)
    finished = store.prepare(check_runs=True)
    want = set(wanted) if indices is not None else None
    done = {i: r for i, r in finished.items() if want is None or i in want}
    resumed = len(done)
    todo = (i for i in wanted if i not in done)
    bar = Progress(len(wanted), len(done), sum(is_failure(r) for r in done.values()), enabled=progress,
                   show=False)
    records = dict(done)
    stop = Stop()
    interrupted = False
    stream = eng.run(jobs_for(campaign, todo), fn=job_fn, stop=stop, code=code)
    try:
        with _CtrlC(stop):
            for rec in stream:
                if rec is None:  # the engine is up
                    bar.start()
                    continue
                rec = store.write(rec)
                records[rec["index"]] = rec
                bar.update(is_failure(rec))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
        close = getattr(stream, "close", None)
        if close is not None:
            close()  # the engine's pools and clusters go now, however the loop ended
    interrupted = interrupted or stop.soft
    ordered = [records[i] for i in sorted(records)]
    wall = time.monotonic() - t0
    summary = summarize(ordered)
    failures = sum(1 for r in ordered if is_failure(r))
    paths = {"csv": str(store.write_csv(ordered))}
    body = {
        "campaign": campaign.canonical(), "source": campaign.source, "fingerprint": store.fp,
        "engine": eng.describe(), "runs_done": len(ordered), "runs": campaign.runs, "failures": failures,
        "failure_rate": failures / len(ordered) if ordered else None, "resumed": resumed,
        "wall_time_s": wall, "interrupted": interrupted, "not_run": len(wanted) - len(ordered),
        "abandoned_runs": sorted(stop.not_run), "code": code, "summary": summary,
        "targets": target_report(campaign, ordered),
        "failed_runs": [public_run(r) for r in ordered if is_failure(r)],
    }
    paths["summary"] = str(store.write_summary(body))
    if plots and ordered:
        from .plots import plot_campaign

        paths["plots"] = plot_campaign(campaign, ordered, store)
    if interrupted:
        raise KeyboardInterrupt(f"{len(ordered)}/{len(wanted)} runs done and stored in {store.root}")
    return {"runs": [public_run(r) for r in ordered], "summary": summary, "failures": failures,
            "resumed": resumed, "wall_time_s": wall,
            "_info": {"paths": paths, "engine": eng.describe(), "targets": body["targets"],
                      "out": str(store.root)}}
