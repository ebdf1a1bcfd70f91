"""Run a campaign: the jobs not yet done, on the chosen engine; each record stored as it arrives; then the
table, the summary and the plots."""

from __future__ import annotations

import time
from pathlib import Path

from .execute import Engine
from .progress import Progress
from .results import ResultsDir, is_failure, summarize, target_report
from .spec import Campaign, CampaignError
from .worker import RunJob


def jobs_for(campaign: Campaign, indices) -> list[RunJob]:
    out = []
    for i in indices:
        values = campaign.values(i)
        out.append(RunJob(i, campaign.run_seed(i), tuple(values.items()), tuple(campaign.sets(values)),
                          campaign.scenario, campaign.controller, campaign.vehicle, campaign.feedback))
    return out


def public_run(rec: dict) -> dict:
    """A run as ``--json`` prints it."""
    return {"index": rec["index"], "seed": rec["seed"], "values": rec["values"], "metrics": rec["metrics"],
            "stable": rec["stable"], "error": rec["error"]}


def run_campaign(campaign: Campaign, out_dir: str | Path, workers: int | None = None,
                 scheduler: str | None = None, progress: bool = True, plots: bool = True,
                 engine: Engine | None = None, indices=None) -> dict:
    """Fly ``campaign`` into ``out_dir`` (resuming what is there) and return the result::

        {"runs": [{index, seed, values, metrics, stable, error}], "summary": {metric: {p50, p95, max}},
         "failures": int, "resumed": int, "wall_time_s": float}

    plus, under ``"_info"``, the paths written, the engine and the target report (not part of --json).
    ``indices``: fly (and report) only these runs of the campaign (default: all); the others are left for
    a later call on the same directory.  ``KeyboardInterrupt`` leaves every finished run on disk (the table
    and summary are written too).
    """
    t0 = time.monotonic()
    eng = engine or Engine.choose(workers, scheduler)
    wanted = range(campaign.runs) if indices is None else sorted(set(indices))
    for i in wanted:
        if not 0 <= i < campaign.runs:
            raise CampaignError(f"run index {i} is outside the campaign's {campaign.runs} runs")
    store = ResultsDir(out_dir, campaign)
    store.prepare()
    want = set(wanted)
    done = {i: r for i, r in store.finished().items() if i in want}
    resumed = len(done)
    todo = [i for i in wanted if i not in done]
    bar = Progress(len(wanted), len(done), sum(is_failure(r) for r in done.values()), enabled=progress,
                   show=False)
    records = dict(done)
    interrupted = False
    try:
        for rec in eng.run(jobs_for(campaign, todo)):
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
    ordered = [records[i] for i in sorted(records)]
    wall = time.monotonic() - t0
    summary = summarize(ordered)
    failures = sum(1 for r in ordered if is_failure(r))
    paths = {"csv": str(store.write_csv(ordered))}
    body = {
        "campaign": campaign.canonical(), "source": campaign.source, "fingerprint": store.fp,
        "engine": eng.describe(), "runs_done": len(ordered), "runs": campaign.runs, "failures": failures,
        "failure_rate": failures / len(ordered) if ordered else None, "resumed": resumed,
        "wall_time_s": wall, "interrupted": interrupted, "summary": summary,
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
