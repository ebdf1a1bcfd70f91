"""The product's main job, end to end: launch the SITL, fly the default mission through ``mars-gcs fly`` over
MAVLink, print the per-waypoint summary and write the plots.

    python -m sitl.mission_demo [--out DIR] [--mission FILE] [--feedback ekf|truth] [--instance N]
                                [--speedup X] [--seed N] [--controller NAME]

Three processes, as a user would run them: ``mars-sitl`` (the simulator and the autopilot, which sends its
telemetry to udp:127.0.0.1:14550+10N), and ``mars-gcs fly`` listening there, started once the SITL is ready
(the autopilot connected to the simulator: both have compiled or loaded their kernels, which on a fresh clone
takes a minute or more; the cold-start lines are echoed, the wait is bounded by ``--startup-timeout``).  Afterwards ``mars-gcs plot``
draws the ground station's log (``DIR/gcs.tlog``: estimate, setpoints, attitude, battery) and the simulator's
flight record (``DIR/flight.tlog``: truth and commands).  Exit status: that of ``mars-gcs fly`` (0 only if
every waypoint was reached, the vehicle landed and disarmed), 2 on a bad argument.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from .cliargs import ArgumentParser


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


STARTUP_TIMEOUT_S = 600.0       # = sitl.launch.STARTUP_TIMEOUT_S (not imported: keeps the demo's start light)
READY_MARGIN_S = 30.0           # the launcher's own start before its processes' start-up wait


def wait_ready(proc: subprocess.Popen, log: Path, instance: int, limit_s: float) -> str | None:
    """Wait until the SITL's log says the autopilot is connected (both processes warmed up), echoing its
    cold-start lines; -> None when ready, else why not (the SITL exited, or ``limit_s`` wall s passed)."""
    ready = f"autopilot: instance {instance} "
    end = time.monotonic() + limit_s
    seen = 0
    while True:
        try:
            lines = log.read_text(errors="replace").splitlines()
        except OSError:
            lines = []
        for line in lines[seen:]:
            if "cold start" in line or line.startswith("error:"):
                print(f"[demo] {line}", flush=True)
        seen = len(lines)
        if any(line.startswith(ready) for line in lines):
            return None
        if proc.poll() is not None:
            return f"the SITL exited with status {proc.returncode} before it was ready"
        if time.monotonic() > end:
            return f"the SITL was not ready within {limit_s:g} s (start-up wait exceeded)"
        time.sleep(0.1)


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m sitl.mission_demo", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    ap.add_argument("--mission", default=str(Path(__file__).resolve().parent.parent / "missions" / "default.plan"),
                    help="mission file (default missions/default.plan)")
    ap.add_argument("--feedback", default="ekf", choices=("ekf", "truth"),
                    help="what the controllers fly on (default ekf: the navigation filter)")
    ap.add_argument("--controller", default="nonlinear", choices=("nonlinear", "baseline"))
    ap.add_argument("--instance", type=int, default=0, help="SITL instance (ports 4560+N, 14550+10N)")
    ap.add_argument("--speedup", type=float, default=0.0, help="0 = as fast as possible (default), 1 = real time")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit for the flight, s")
    ap.add_argument("--startup-timeout", type=float, default=STARTUP_TIMEOUT_S,
                    help="wall-clock limit for the SITL's start-up (kernels compiled on a cold cache), s")
    args = ap.parse_args(argv)
    if not Path(args.mission).is_file():
        ap.error(f"--mission {args.mission}: no such file")
    if args.instance < 0 or args.speedup < 0:
        ap.error("--instance and --speedup must not be negative")
    if not args.startup_timeout > 0:
        ap.error("--startup-timeout must be > 0 s")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    port = 14550 + 10 * args.instance
    py = sys.executable
    sitl_cmd = [py, "-m", "sitl.launch", "--speedup", f"{args.speedup:g}", "--instance", str(args.instance),
                "--feedback", args.feedback, "--controller", args.controller, "--seed", str(args.seed),
                "--out", f"udp:127.0.0.1:{port}", "--log", str(out), "--startup-timeout", f"{args.startup_timeout:g}"]
    print(f"[demo] launching the SITL: {' '.join(sitl_cmd[1:])}", flush=True)
    wall0 = time.monotonic()
    with open(out / "sitl.log", "w") as sitl_log:
        sitl = subprocess.Popen(sitl_cmd, stdout=sitl_log, stderr=subprocess.STDOUT)
        try:
            why = wait_ready(sitl, out / "sitl.log", args.instance, args.startup_timeout + READY_MARGIN_S)
            if why:
                print(f"[demo] {why}; the SITL's output is in {out / 'sitl.log'}", file=sys.stderr)
                return 1
            startup = time.monotonic() - wall0
            print(f"[demo] SITL ready after {startup:.1f} s", flush=True)
            t_fly = time.monotonic()
            fly_cmd = [py, "-m", "gcs_tools.cli", "fly", args.mission, "--connect", f"udpin:127.0.0.1:{port}",
                       "--json", "--log", str(out / "gcs.tlog"), "--timeout", f"{args.timeout:g}", "--wait", "60"]
            print(f"[demo] flying {args.mission} with mars-gcs fly over MAVLink (udp:127.0.0.1:{port})", flush=True)
            fly = subprocess.run(fly_cmd, capture_output=True, text=True)
            wall = time.monotonic() - t_fly
        finally:
            _stop(sitl)
    if fly.returncode == 2 or not fly.stdout.strip():
        print(fly.stderr.strip() or "[demo] mars-gcs fly produced no result", file=sys.stderr)
        print(f"[demo] the SITL's output is in {out / 'sitl.log'}", file=sys.stderr)
        return fly.returncode or 1
    res = json.loads(fly.stdout.strip().splitlines()[-1])
    res.update(feedback=args.feedback, controller=args.controller, startup_s=round(startup, 2))
    (out / "summary.json").write_text(json.dumps(res, indent=2) + "\n")
    print()
    print(f"mission {args.mission} ({args.feedback} feedback, {args.controller} controller)")
    print(" seq  reached  error (m)")
    for r in res["reached"]:
        e = f"{r['error_m']:.3f}" if r["error_m"] is not None else "-"
        print(f"{r['seq']:4d}  {'yes' if r['reached'] else 'NO':>7}  {e:>9}")
    print(f"landed {res['landed']}, disarmed {res['disarmed']}, landing error {res['landing_error_m']:.3f} m")
    print(f"simulated flight {res['flight_time_s']:.1f} s in {wall:.1f} s of wall time "
          f"({res['flight_time_s'] / wall:.1f}x real time, mars-gcs fly start to exit); SITL start-up {startup:.1f} s")
    plots = []
    for log in ("gcs.tlog", "flight.tlog"):
        if (out / log).is_file():
            p = subprocess.run([py, "-m", "gcs_tools.cli", "plot", str(out / log), "--out", str(out / "plots")],
                               capture_output=True, text=True)
            if p.returncode == 0:
                plots += p.stdout.split()
            else:
                print(f"[demo] plotting {log} failed: {p.stderr.strip()}", file=sys.stderr)
    print("plots:\n  " + "\n  ".join(plots))
    print(f"summary: {out / 'summary.json'}  result: {'OK' if res['ok'] else 'FAILED'}")
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
