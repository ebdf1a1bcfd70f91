"""Filter-consistency harness (issue 13): fly a scenario with the navigation filter in the loop over many seeds
and judge the estimate against the truth: per seed and pooled, tilt rms, heading rms with the filter's own
heading sigma, velocity rms, height rms, position drift, time-averaged NEES (tilt, heading, velocity, position)
and NIS per aiding source (``autopilot.estimation.consistency``), against the issue's targets.

    python bench/consistency.py [--scenario complex-gust] [--seeds 10 | A:B] [--workers 2] [--duration S]
                                [--set NAME=VALUE ...] [--ekf NAME=VALUE ...] [--json]

In process, nonlinear controller, ``--feedback ekf``, through ``sitl.scenarios.run.run_scenario`` (the scenario
JSON's ``est_*`` fields).  Exit status 0 whether or not the targets are met (the JSON's ``pass`` and the
last line say); bad input: one line ``error: ...``, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autopilot.estimation.consistency import KEYS, NEES_BAND, TARGETS, judge, pooled, table  # noqa: E402


def fly(scenario: str, seed: int, sets=(), ekf=None, duration=None) -> dict:
    """One in-process flight with the filter in the loop; the figures of ``KEYS``, NEES, NIS, rejects."""
    from sitl.scenarios.run import run_scenario

    o = run_scenario(scenario, "nonlinear", seed=seed, sets=list(sets), feedback="ekf", ekf=ekf or None,
                     duration=duration)
    o.pop("_log", None)
    f = {"seed": seed, "stable": o["stable"], **{k: o.get(k) for k in KEYS},
         "est_nees": o.get("est_nees"), "est_nis": o.get("est_nis"),
         "innovation_rejects": o.get("innovation_rejects"), "wall_time_s": o["wall_time_s"]}
    f["misses"] = judge(f)
    return f


def run(scenario: str = "complex-gust", seeds=range(10), workers: int = 1, sets=(), ekf=None,
        duration=None) -> dict:
    seeds = list(seeds)
    if workers > 1 and len(seeds) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(min(workers, len(seeds))) as pool:
            futs = [pool.submit(fly, scenario, s, tuple(sets), ekf, duration) for s in seeds]
            rows = [f.result() for f in futs]
    else:
        rows = [fly(scenario, s, sets, ekf, duration) for s in seeds]
    pool_ = pooled(rows)
    return {"scenario": scenario, "feedback": "ekf", "controller": "nonlinear", "duration_s": duration,
            "sets": list(sets), "ekf_overrides": dict(ekf or {}), "targets": TARGETS, "nees_band": NEES_BAND,
            "per_seed": rows, "pooled": pool_,
            "pass": pool_["seeds_passing"] == pool_["seeds"] and not pool_["misses"]}


def _kv(items: list[str], what: str) -> dict:
    out = {}
    for it in items:
        name, sep, val = it.partition("=")
        if not sep or not name:
            raise ValueError(f"{what} {it!r}: expected NAME=VALUE")
        out[name.strip()] = val.strip()
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/consistency.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="complex-gust")
    ap.add_argument("--seeds", default="10", help="N (seeds 0..N-1) or A:B (seeds A..B-1) (default 10)")
    ap.add_argument("--workers", type=int, default=1, help="processes (default 1; 2 uses both cores)")
    ap.add_argument("--duration", type=float, default=None, help="cut the flight to S seconds")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="plant / sensor override")
    ap.add_argument("--ekf", action="append", default=[], metavar="NAME=VALUE",
                    help="navigation-filter parameter by field name (autopilot.estimation.EkfParams)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        a0, sep, b0 = a.seeds.partition(":")
        try:
            seeds = range(int(a0), int(b0)) if sep else range(int(a0))
        except ValueError:
            raise ValueError(f"--seeds {a.seeds!r}: expected N or A:B (whole numbers)") from None
        if len(seeds) < 1:
            raise ValueError(f"--seeds {a.seeds!r} gives no seed")
        if a.workers < 1:
            raise ValueError("--workers must be >= 1")
        if a.duration is not None and not (math.isfinite(a.duration) and a.duration > 0):
            raise ValueError("--duration must be > 0")
        ekf = {k: float(v) for k, v in _kv(a.ekf, "--ekf").items()}
        from sitl.scenarios.run import ScenarioError
        try:
            res = run(a.scenario, seeds, a.workers, a.set, ekf, a.duration)
        except ScenarioError as exc:
            raise ValueError(str(exc)) from None
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(res))
    else:
        print(table(res["per_seed"], res["pooled"]))
        for r in res["per_seed"]:
            for m in r["misses"]:
                print(f"seed {r['seed']}: {m}")
        for m in res["pooled"]["misses"]:
            print(f"pooled: {m}")
        print("PASS" if res["pass"] else f"FAIL ({res['pooled']['seeds'] - res['pooled']['seeds_passing']} of "
              f"{res['pooled']['seeds']} seeds miss a target)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
