"""``python -m sitl.campaign FILE [--workers N] [--scheduler local|ADDRESS] [--out DIR] [--json] [--no-plots]
[--strict] [--worker-timeout S] [--accept-other-code] [--job MODULE:FUNC]``: fly a Monte Carlo campaign (see
sitl/campaign/spec.py for the file).

Without --scheduler the runs go to a local process pool of N workers (default: the cores available);
``--scheduler local`` starts a Dask LocalCluster of N worker processes on 127.0.0.1; any other value is the
address of a running Dask scheduler (e.g. tcp://127.0.0.1:8786), which must have a worker within
--worker-timeout seconds (default 30).  Results go to DIR (default campaign-out/<file name>), one file per
run as it finishes; running again with the same --out skips the runs already done -- if they were made by
the same code (the code fingerprint of sitl/ and autopilot/ in every record; --accept-other-code keeps
records of other code).  Progress on stderr (none with --json, which prints one JSON object at the end).
Ctrl-C: the runs in flight finish and are kept; a second Ctrl-C abandons them (they fly on resume).
--job MODULE:FUNC replaces the flight by another job function (tests, benchmarks: sitl.campaign.standin).
Exit status: 0 done (failed runs are results, recorded with their reason), 1 with --strict if any run
failed, 2 bad input (file, flags, results directory), 130 interrupted (finished runs kept).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from ..cliargs import ArgumentParser
from ..jsonsafe import json_safe
from .execute import WORKER_WAIT_S, Engine
from .run import run_campaign
from .spec import CampaignError, load_campaign
from .worker import fly


def job_function(spec: str):
    """``MODULE:FUNC`` -> the function (CampaignError, one line, if it is not one)."""
    import importlib

    mod, _, name = spec.partition(":")
    try:
        fn = getattr(importlib.import_module(mod), name) if mod and name else None
    except (ImportError, AttributeError, ValueError) as exc:
        raise CampaignError(f"--job {spec}: {type(exc).__name__}: {exc}") from None
    if not callable(fn):
        raise CampaignError(f"--job {spec}: expected MODULE:FUNC naming a function")
    return fn


def _fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, float) and math.isinf(x):
        return "inf"
    return f"{x:.4g}"


def report(camp, res: dict) -> str:
    info = res["_info"]
    n = len(res["runs"])
    lines = [f"campaign {camp.source}: {camp.scenario}, {camp.controller} controller, {camp.feedback} feedback, "
             f"{n} runs ({res['resumed']} resumed), {res['failures']} failed "
             f"({100.0 * res['failures'] / max(n, 1):.1f} %), {res['wall_time_s']:.1f} s on {info['engine']}"]
    tg = info["targets"]
    lines.append(f"{'metric':28s} {'p50':>9s} {'p95':>9s} {'max':>9s}  target")
    for k, s in res["summary"].items():
        t = tg.get(k)
        tt = (f"<= {t['limit']:g} {t['units']}, met by {100 * t['met_fraction']:.1f} % of the runs"
              if t and t["met_fraction"] is not None and math.isfinite(t["limit"]) else "")
        lines.append(f"{k:28s} {_fmt(s['p50']):>9s} {_fmt(s['p95']):>9s} {_fmt(s['max']):>9s}  {tt}")
    fails = [r for r in res["runs"] if r["error"] or not r["stable"]]
    for r in fails[:10]:
        lines.append(f"failed run {r['index']} (seed {r['seed']}): {r['error']}")
    if len(fails) > 10:
        lines.append(f"... and {len(fails) - 10} more failed runs (see results.csv)")
    lines.append(f"results: {info['paths']['csv']}, {info['paths']['summary']}"
                 + (f", {len(info['paths'].get('plots', []))} plots in {info['out']}" if info["paths"].get("plots")
                    else ""))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m sitl.campaign", description=__doc__)
    ap.add_argument("file", help="campaign file (TOML)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: the cores)")
    ap.add_argument("--scheduler", default=None, metavar="local|ADDRESS",
                    help="run on Dask: 'local' starts a LocalCluster, else a scheduler address")
    ap.add_argument("--out", default=None, metavar="DIR", help="results directory (default campaign-out/<name>)")
    ap.add_argument("--json", action="store_true", help="no progress; print one JSON object at the end")
    ap.add_argument("--no-plots", action="store_true", help="skip the plots")
    ap.add_argument("--strict", action="store_true", help="exit status 1 if any run failed")
    ap.add_argument("--worker-timeout", type=float, default=WORKER_WAIT_S, metavar="S",
                    help="seconds a scheduler address may have no worker (default %(default)g)")
    ap.add_argument("--accept-other-code", action="store_true",
                    help="resume from finished runs made by other code (another code fingerprint)")
    ap.add_argument("--job", default=None, metavar="MODULE:FUNC",
                    help="the function flying one run (default sitl.campaign.worker:fly; for tests, benchmarks)")
    args = ap.parse_args(argv)
    try:
        camp = load_campaign(args.file)
        eng = Engine.choose(args.workers, args.scheduler, args.worker_timeout)
        fn = job_function(args.job) if args.job else fly
        out = args.out or str(Path("campaign-out") / Path(args.file).stem)
        res = run_campaign(camp, out, engine=eng, progress=not args.json, plots=not args.no_plots, job_fn=fn,
                           accept_other_code=args.accept_other_code)
    except CampaignError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        msg = str(exc) or "campaign interrupted"
        print(f"\ninterrupted: {msg}; run the same command again to resume", file=sys.stderr)
        return 130
    if args.json:
        pub = {k: v for k, v in res.items() if not k.startswith("_")}
        print(json.dumps(json_safe(pub)))
    else:
        print(report(camp, res))
    return 1 if args.strict and res["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
