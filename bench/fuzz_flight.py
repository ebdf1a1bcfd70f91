"""Fuzzing in flight, the longer run: the square mission flown by a pymavlink ground station against real
``mars-sitl`` processes while a seeded stream of hostile datagrams hits the vehicle's GCS port (the same
harness as tests/test_e2e_fuzz_flight.py, more datagrams and several seeds).

    python bench/fuzz_flight.py [--seeds 3] [--rate 1000]

Prints per seed: datagrams sent by kind, crashes (0), mission/parameters/mode unchanged, waypoint errors
(truth, m), and the vehicle's GCS-link counters.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def main(argv=None) -> int:
    from e2e_helpers import sim_reach_report
    from test_e2e_fuzz_flight import fly_fuzzed

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--rate", type=float, default=1000.0, help="fuzz datagrams per wall second")
    args = ap.parse_args(argv)
    bad = 0
    for seed in range(args.seeds):
        with tempfile.TemporaryDirectory() as d:
            fz, rows, targets, mission, p0, p1, modes, stats, truth, g = fly_fuzzed(Path(d), seed, args.rate)
        report = sim_reach_report(g.seen.reached, targets, truth)
        same_mission = [(it.command, it.x, it.y) for it in mission] == [(r[1], r[6], r[7]) for r in rows]
        ok = same_mission and p0 == p1 and all(r[2] is not None and r[2] < 0.5 for r in report)
        bad += not ok
        print(f"seed {seed}: sent {fz.total} {fz.sent}; mission unchanged {same_mission}; parameters unchanged "
              f"{p0 == p1}; modes {modes}; waypoint errors (truth, m) "
              f"{[round(r[2], 3) if r[2] is not None else None for r in report]}; vehicle counters {stats}")
    print(f"fuzz_flight_failures {bad} of {args.seeds}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
