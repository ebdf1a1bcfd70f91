"""Campaign submission benchmark: the parent's CPU per queued run must not grow with the queue.

The real submission loop (``Engine.run``: jobs drawn lazily from ``jobs_for``, the sliding window, the
completion queue, the start announcements) over N queued runs of a trivial stand-in job
(``sitl.campaign.standin:instant``, no flight), on the local process pool.  The parent's CPU time
(``time.process_time``: all its threads, the pool's manager thread included; not the workers') is
printed per 1 000 runs for N = 1 000, 10 000 and 100 000 -- linear in runs means a constant figure:

    campaign_queue_load <1-min load average before> <after>
    campaign_queue_cpu_ms_per_1000 <N> <ms>  (wall <s>, <runs/s> runs/s)
    campaign_queue_linear <ratio>           cpu per run at the largest N / at the smallest (last line)

``--sizes 1000,10000`` for a quicker check; ``--workers N`` (default 2).  ``--store`` goes through
``run_campaign`` instead (every record written to a results directory, fsync'd), for the full parent cost.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

from sitl.campaign import parse_campaign, run_campaign, standin
from sitl.campaign.execute import Engine
from sitl.campaign.run import jobs_for

TEXT = """\
scenario = "hover-steps"
runs = {runs}
seed = 1
[dispersions]
air_density = {{ dist = "uniform", low = 0.0145, high = 0.0185 }}
"""


def measure(n: int, workers: int, store: bool) -> tuple[float, float]:
    camp = parse_campaign(TEXT.format(runs=n), "bench.toml")
    c0, w0 = time.process_time(), time.perf_counter()
    if store:
        with tempfile.TemporaryDirectory(prefix="bench-queue-") as d:
            res = run_campaign(camp, d, workers=workers, progress=False, plots=False, job_fn=standin.instant,
                               code="bench")
            got = len(res["runs"])
    else:
        got = sum(1 for r in Engine("local", workers).run(jobs_for(camp, range(n)), fn=standin.instant)
                  if r is not None)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    if got != n:
        raise SystemExit(f"error: {got} records for {n} runs")
    return cpu, wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1000,10000,100000", help="queued runs, comma-separated")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--store", action="store_true", help="through run_campaign, records written to disk")
    args = ap.parse_args(argv)
    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        print(f"error: --sizes: expected integers, got {args.sizes!r}", file=sys.stderr)
        return 2
    if not sizes or min(sizes) < 1 or args.workers < 1:
        print("error: --sizes and --workers must be >= 1", file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    per = {}
    for n in sizes:
        cpu, wall = measure(n, args.workers, args.store)
        per[n] = cpu / n
        print(f"campaign_queue_cpu_ms_per_1000 {n} {1e6 * cpu / n:.1f}  (wall {wall:.1f} s, {n / wall:.0f} runs/s)",
              flush=True)
    print(f"campaign_queue_load {load0:.2f} {os.getloadavg()[0]:.2f}")
    print(f"campaign_queue_linear {per[max(sizes)] / per[min(sizes)]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
