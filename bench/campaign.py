"""Campaign engines benchmark: the 40-run hover-steps campaign (campaigns/hover-steps-40.toml) on the local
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
import sys
import tempfile
import time
from pathlib import Path

from sitl.campaign import load_campaign, run_campaign
from sitl.jsonsafe import json_safe

CAMPAIGN = Path(__file__).resolve().parents[1] / "campaigns" / "hover-steps-40.toml"


def fly(camp, workers: int, scheduler: str | None) -> tuple[float, list[dict], int]:
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as d:
        t0 = time.perf_counter()
        res = run_campaign(camp, d, workers=workers, scheduler=scheduler, progress=False, plots=False)
        wall = time.perf_counter() - t0
    return wall, res["runs"], res["failures"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=None, help="fly only the first N runs of the campaign")
    args = ap.parse_args(argv)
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
