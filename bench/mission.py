"""Mission benchmark (issue 8): ``missions/five.plan`` (take-off, 5 waypoints, land) flown at ``--speedup 0`` by
``mars-gcs fly`` over MAVLink, timed from the start of ``mars-gcs fly`` to its exit.

Each repetition starts ``mars-sitl --speedup 0 --instance N --out udp:127.0.0.1:PORT`` and waits until its
autopilot is up (not timed: the simulator's start-up is not part of the mission), then runs
``mars-gcs fly FILE --connect udpin:127.0.0.1:PORT --json`` and times it: connection, upload, arming, the
flight, landing and disarm, the per-waypoint report.  ``flight_time_s`` is the vehicle's simulated flight
time (from ``mars-gcs fly``'s JSON).  Printed:

    mission_load <1-min load average before> <after>     (other work on the machine skews the figures)
    mission_run <k> flight_time_s <s> wall_s <s> rtf <x> ok <bool> cpu_s <s>  (CPU of every process of the
                                                   run, the SITL's start-up included: the cost without the load)
    mission_wall_s <median>
    mission_rtf <median of simulated flight time / wall time>   (last line; the target is >= 10)

Exit status 1 if a flight failed (``ok`` false), 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MISSION = REPO / "missions" / "five.plan"


def _stop(p: subprocess.Popen) -> None:
    import signal

    for sig, wait in ((signal.SIGINT, 20.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        if p.poll() is not None:
            return
        p.send_signal(sig)
        try:
            p.wait(wait)
        except subprocess.TimeoutExpired:
            continue


def fly_once(mission: Path, instance: int, feedback: str, log_dir: Path, timeout: float) -> dict:
    port = 14550 + 10 * instance
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    err = log_dir / f"mars-sitl-{instance}.err"
    with open(err, "wb") as fe:
        sitl = subprocess.Popen([sys.executable, "-m", "sitl.launch", "--speedup", "0", "--instance", str(instance),
                                 "--feedback", feedback, "--out", f"udp:127.0.0.1:{port}"],
                                cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=fe, stderr=fe,
                                start_new_session=True)
        try:
            end = time.monotonic() + 120
            while f"autopilot: instance {instance}" not in err.read_text(errors="replace"):
                if sitl.poll() is not None or time.monotonic() > end:
                    raise RuntimeError(f"mars-sitl did not start: {err.read_text(errors='replace')[-500:]}")
                time.sleep(0.05)
            t0 = time.perf_counter()
            fly = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "fly", str(mission), "--connect",
                                  f"udpin:127.0.0.1:{port}", "--json", "--wait", "60", "--timeout", f"{timeout:g}"],
                                 cwd=REPO, env=env, capture_output=True, text=True)
            wall = time.perf_counter() - t0
        finally:
            _stop(sitl)
    if not fly.stdout.strip():
        raise RuntimeError(f"mars-gcs fly printed nothing (exit {fly.returncode}): {fly.stderr.strip()[-500:]}")
    res = json.loads(fly.stdout.strip().splitlines()[-1])
    return {"flight_time_s": float(res["flight_time_s"]), "wall_s": wall, "ok": bool(res["ok"]),
            "reached": res["reached"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python bench/mission.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", default=str(MISSION), help="mission file (default missions/five.plan)")
    ap.add_argument("--repeat", type=int, default=3, help="flights (the median is reported; default 3)")
    ap.add_argument("--instance", type=int, default=60, help="first SITL instance (flight k uses N+k: ports "
                    "4560+N+k, 14550+10(N+k))")
    ap.add_argument("--feedback", default="truth", choices=("truth", "ekf"))
    ap.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit per flight, s")
    args = ap.parse_args(argv)
    if args.repeat < 1 or not 0 <= args.instance <= 255 - args.repeat or not Path(args.mission).is_file():
        print("error: bench/mission.py: --repeat >= 1, --instance 0..(255 - repeat) and an existing --mission",
              file=sys.stderr)
        return 2
    load0 = os.getloadavg()[0]
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench-mission-") as d:
        for k in range(args.repeat):
            ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            # a fresh instance (ports) per flight: the last one's sockets may still be closing
            r = fly_once(Path(args.mission), args.instance + k, args.feedback, Path(d), args.timeout)
            ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            r["cpu_s"] = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
            r["rtf"] = r["flight_time_s"] / r["wall_s"]
            runs.append(r)
            print(f"mission_run {k} flight_time_s {r['flight_time_s']:.1f} wall_s {r['wall_s']:.1f} "
                  f"rtf {r['rtf']:.2f} ok {r['ok']} cpu_s {r['cpu_s']:.1f} (all processes, start-up included)",
                  flush=True)
    print(f"mission_load {load0:.2f} {os.getloadavg()[0]:.2f}")
    print(f"mission_wall_s {statistics.median(r['wall_s'] for r in runs):.1f}")
    print(f"mission_rtf {statistics.median(r['rtf'] for r in runs):.2f}")
    return 0 if all(r["ok"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
