"""Campaign benchmarks.  First the CPU cost of one campaign run: runs of ``campaigns/complex-gust-robustness.toml``
(complex-gust, dispersed plant and gust) flown one after the other in this process by the campaign worker's own
``fly`` (``sitl.campaign.worker``), on truth and on the navigation filter (``feedback = "ekf"``), after one
warm-up run each (kernels loaded): CPU s per run (user + system of this process), with the load and the
reference workload (``bench/plant.py``'s plant kernel alone, timed in the same run) beside each figure::

    campaign_cpu_s_per_run truth|ekf <s> (load L on N cores; reference plant_cpu_rtf R, cpu x ref <product>)

(the reference on this process's CPU time; ``cpu x ref``: CPU s per run times the reference's speed -- about
constant across machines and loads; the
target for a filter run is <= 2 CPU-s on the idle machine.)  ``--cpu-runs N`` sets the runs per feedback
(default 3), ``--cpu-only`` stops there.

Then the engines: the 40-run hover-steps campaign (campaigns/hover-steps-40.toml) on the local
process pool with 1 and with 2 workers, and on a Dask LocalCluster with 2 workers.

Wall times include starting the pool or the cluster (what a user waits for).  Printed:

    campaign_load <1-min load average before> <after>   (other work on the machine skews the figures)
    campaign_wall_s <engine> <s>                          per engine
    campaign_identical yes|NO                             every run's metrics bit for bit across the engines
    dask_overhead_s <s>                                   (Dask 2 workers - local pool 2 workers) / runs
    campaign_speedup <ratio>                              local pool: 1 worker / 2 workers (last line)

Exit status 1 if the engines disagree.  ``--runs N`` flies fewer runs (a quick check).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sitl.campaign import load_campaign, run_campaign  # noqa: E402
from sitl.jsonsafe import json_safe  # noqa: E402

CAMPAIGN = Path(__file__).resolve().parents[1] / "campaigns" / "hover-steps-40.toml"
CPU_CAMPAIGN = Path(__file__).resolve().parents[1] / "campaigns" / "complex-gust-robustness.toml"
REF_SECONDS = 10.0


def cpu_per_run(feedback: str, runs: int) -> tuple[float, list[float], int]:
    """-> (median CPU s per run, each run's CPU s, failures) of ``runs`` runs of the complex-gust campaign."""
    from sitl.campaign.run import job_for
    from sitl.campaign.worker import fly as fly_run

    camp = dataclasses.replace(load_campaign(CPU_CAMPAIGN), feedback=feedback)
    fly_run(job_for(camp, 0))              # warm-up: the kernels of this feedback loaded (numba's cache)
    cpus, failed = [], 0
    for i in range(1, runs + 1):
        c0 = time.process_time()
        rec = fly_run(job_for(camp, i))
        cpus.append(time.process_time() - c0)
        failed += rec["error"] is not None
    return statistics.median(cpus), cpus, failed


def cpu_figures(runs: int) -> None:
    from plant import reference_both

    ref0, load0 = reference_both(REF_SECONDS)[1], os.getloadavg()[0]
    res = {fb: cpu_per_run(fb, runs) for fb in ("truth", "ekf")}
    ref = (ref0 + reference_both(REF_SECONDS)[1]) / 2
    load = max(load0, os.getloadavg()[0])
    for fb, (med, cpus, failed) in res.items():
        print(f"campaign_cpu_s_per_run {fb} {med:.3f} (load {load:.1f} on {os.cpu_count()} cores; reference "
              f"plant_cpu_rtf {ref:.1f}, cpu x ref {med * ref:.1f}; {runs} runs of {CPU_CAMPAIGN.name}: "
              f"{' '.join(f'{c:.2f}' for c in cpus)} s, {failed} failed)", flush=True)


def fly(camp, workers: int, scheduler: str | None) -> tuple[float, list[dict], int]:
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as d:
        t0 = time.perf_counter()
        res = run_campaign(camp, d, workers=workers, scheduler=scheduler, progress=False, plots=False)
        wall = time.perf_counter() - t0
    return wall, res["runs"], res["failures"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=None, help="fly only the first N runs of the campaign")
    ap.add_argument("--cpu-runs", type=int, default=3, help="complex-gust runs per feedback for the CPU figure")
    ap.add_argument("--cpu-only", action="store_true", help="only the CPU per run (not the engines)")
    args = ap.parse_args(argv)
    if args.cpu_runs < 1 or (args.runs is not None and args.runs < 1):
        print("error: bench/campaign.py: --runs and --cpu-runs must be >= 1", file=sys.stderr)
        return 2
    cpu_figures(args.cpu_runs)
    if args.cpu_only:
        return 0
    camp = load_campaign(CAMPAIGN)
    if args.runs is not None:
        camp = dataclasses.replace(camp, runs=args.runs)
    load0 = os.getloadavg()[0]
    walls, runs = {}, {}
    for name, workers, scheduler in (("local1", 1, None), ("local2", 2, None), ("dask2", 2, "local")):
        wall, rr, failures = fly(camp, workers, scheduler)
        walls[name], runs[name] = wall, json.dumps(json_safe(rr))
        print(f"campaign_wall_s {name} {wall:.2f}  ({camp.runs} runs, {failures} failed, "
              f"{wall / camp.runs:.2f} s/run)", flush=True)
    print(f"campaign_load {load0:.2f} {os.getloadavg()[0]:.2f}")
    same = len(set(runs.values())) == 1
    print(f"campaign_identical {'yes' if same else 'NO'}")
    print(f"dask_overhead_s {(walls['dask2'] - walls['local2']) / camp.runs:.3f}")
    print(f"campaign_speedup {walls['local1'] / walls['local2']:.2f}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
