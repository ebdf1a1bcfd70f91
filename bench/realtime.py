"""Real-time factor of the SITL: ``complex-gust`` with the navigation filter (``--feedback ekf``) and the
nonlinear controller, flown twice per repeat -- in process (``--shell inprocess``), and through the sitl and
autopilot processes over the lockstep HIL link at ``--speedup 0`` (``--shell lockstep``).

    python bench/realtime.py [--repeat N] [--duration S] [--seed N]

rtf = simulated seconds / wall seconds of the flight itself: the in-process runner's wall time from the
first tick to the last, the sitl process's from the autopilot's connection to the end of the run (both
exclude interpreter start-up and imports, which the ``*_e2e_s`` figures include).  With ``--repeat N`` the
median of N is quoted (other work on the machine moves single runs; the load average is printed).  The CPU
figures are the processes' own accounting (user + system) over the flight: ``cpu_rtf`` = simulated s / CPU s
(in process), simulated s / the busier process's CPU s (lockstep: the pipelined pair on two free cores) --
what the code would reach on an otherwise idle machine, apart from the link's wake-up latencies.  Both shells fly the same flight bit for bit; the script checks the
two flights' tracking figures agree.

The last two lines are ``inprocess_rtf <ratio>`` and ``lockstep_rtf <ratio>``.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl.scenarios.run import run_scenario  # noqa: E402

SCENARIO, CONTROLLER, FEEDBACK = "complex-gust", "nonlinear", "ekf"


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def fly(shell: str, seed: int, duration: float | None) -> dict:
    c0, ch0, w0 = time.process_time(), _children_cpu(), time.perf_counter()
    r = run_scenario(SCENARIO, CONTROLLER, seed=seed, feedback=FEEDBACK, shell=shell, duration=duration)
    e2e = time.perf_counter() - w0
    sim = float(r["sim_time_s"])
    wall = float(r["wall_time_s"])
    if shell == "inprocess":
        cpu = time.process_time() - c0
        cpu_bound = sim / cpu
    else:   # each process's CPU over the flight; on two free cores the busier one bounds the pipelined pair
        c = r["link"]["cpu_s"]
        cpu = c["sitl"] + c["autopilot"]
        cpu_bound = sim / max(c["sitl"], c["autopilot"])
        print(f"  lockstep cpu over the flight: sitl {c['sitl']:.2f} s, autopilot {c['autopilot']:.2f} s; "
              f"children incl. start-up {_children_cpu() - ch0:.2f} s", flush=True)
    return {"sim_s": sim, "wall_s": wall, "rtf": sim / wall, "e2e_s": e2e, "cpu_s": cpu, "cpu_rtf": cpu_bound,
            "rms_error_m": r["rms_error_m"], "est_vel_rms_mps": r.get("est_vel_rms_mps"), "stable": r["stable"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="flights per shell, the median quoted (default 1)")
    ap.add_argument("--duration", type=float, default=None, help="simulated s (default: the scenario's 66 s)")
    ap.add_argument("--seed", type=int, default=0, help="run seed (default 0)")
    args = ap.parse_args(argv)
    if args.repeat < 1 or (args.duration is not None and not args.duration > 0):
        print("error: --repeat must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    fly("inprocess", args.seed, 1.0)          # load the compiled kernels once (numba's on-disk cache)
    runs: dict[str, list[dict]] = {"inprocess": [], "lockstep": []}
    for i in range(args.repeat):
        for shell in ("inprocess", "lockstep"):
            load = os.getloadavg()[0]
            r = fly(shell, args.seed, args.duration)
            runs[shell].append(r)
            print(f"{shell:9s} run {i + 1}: sim {r['sim_s']:.1f} s, wall {r['wall_s']:.2f} s, rtf {r['rtf']:.2f}, "
                  f"cpu {r['cpu_s']:.2f} s (cpu_rtf {r['cpu_rtf']:.2f}), e2e {r['e2e_s']:.2f} s, "
                  f"rms_error_m {r['rms_error_m']:.4f}, load {load:.1f} on {os.cpu_count()} cores", flush=True)
    a, b = runs["inprocess"][0], runs["lockstep"][0]
    if a["rms_error_m"] != b["rms_error_m"] or a["sim_s"] != b["sim_s"]:
        print(f"warning: the shells flew different flights (rms {a['rms_error_m']} vs {b['rms_error_m']})",
              file=sys.stderr)
    med = {s: {k: statistics.median(r[k] for r in rs) for k in ("rtf", "cpu_rtf", "e2e_s")}
           for s, rs in runs.items()}
    for s in ("inprocess", "lockstep"):
        print(f"{s}_cpu_rtf {med[s]['cpu_rtf']:.2f}")
        print(f"{s}_e2e_s {med[s]['e2e_s']:.2f}")
    print(f"load_avg_1min {os.getloadavg()[0]:.1f}")
    print(f"inprocess_rtf {med['inprocess']['rtf']:.2f}")
    print(f"lockstep_rtf {med['lockstep']['rtf']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
