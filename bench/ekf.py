"""Navigation-filter cost per IMU sample on a synthetic take-off / translate / land flight.

Feeds every sample (500 Hz IMU, 50 Hz rangefinder, 30 Hz camera, 10 Hz inclinometer) to
``autopilot.estimation.NavFilter`` in arrival order and calls ``output()`` after every IMU sample, as the
flight core does; the stream is generated beforehand (tests/test_estimation_synth.py) and not timed.
Prints the accuracy reached, the wall-clock cost and, as the last line, ``ekf_us_per_imu <mean CPU
microseconds of this process per IMU sample>`` (best of ``--repeat`` runs).  CPU time rather than wall
time because the 2-core machine is shared: under load the wall figure includes waiting for a core.

    python bench/ekf.py [--repeat N] [--seed N] [--profile]
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from autopilot.estimation import EkfParams, NavFilter  # noqa: E402
from autopilot.inputs import ImuSample  # noqa: E402


def _synth():
    spec = importlib.util.spec_from_file_location("estimation_synth", ROOT / "tests" / "test_estimation_synth.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["estimation_synth"] = mod
    spec.loader.exec_module(mod)
    return mod


def run_once(samples, flags, gravity):
    est = NavFilter(EkfParams(), gravity)
    est.reset(0, position_ned=(0.0, 0.0, -0.2), yaw=0.3)
    est.set_on_ground(True)
    handle, output, ground = est.handle, est.output, est.set_on_ground
    n = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for s, g in zip(samples, flags, strict=True):
        handle(s)
        if g is not None:
            output()
            ground(g)
            n += 1
    return (time.perf_counter() - t0) / n * 1e6, (time.process_time() - c0) / n * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--profile", action="store_true")
    a = ap.parse_args(argv)
    if a.repeat < 1:
        print("bench/ekf.py: --repeat must be >= 1", file=sys.stderr)
        return 2
    syn = _synth()
    stream = syn.make_stream(seed=a.seed)
    traj = stream.traj
    flags = [traj.on_ground(s.t_us * 1e-6) if type(s) is ImuSample else None for s in stream.samples]
    if a.profile:
        import cProfile
        import pstats
        cProfile.runctx("run_once(stream.samples, flags, syn.G_MARS)", globals(), locals(), "/tmp/ekf.prof")
        pstats.Stats("/tmp/ekf.prof").sort_stats("tottime").print_stats(25)
    run_once(stream.samples[:5000], flags[:5000], syn.G_MARS)          # compile / warm caches
    best = best_cpu = float("inf")
    for _ in range(a.repeat):
        us, cpu = run_once(stream.samples, flags, syn.G_MARS)
        best, best_cpu = min(best, us), min(best_cpu, cpu)
    run = syn.fly(NavFilter(EkfParams(), syn.G_MARS), stream)
    m = run.window(traj.takeoff, traj.touchdown)
    drift = np.linalg.norm(run.pos[-1, :2] - run.truth_pos[-1, :2]) / traj.horizontal_path() * 100
    print(f"flight {traj.end:.0f} s, {len(run.t)} IMU samples, seed {a.seed}")
    print(f"est_vel_rms_mps {run.rms(run.vel_err(), m):.4f}")
    print(f"est_att_rms_deg {run.rms(run.att_err_deg(), m):.4f}")
    print(f"est_height_rms_m {run.rms(run.hgt_err(), m):.4f}")
    print(f"est_pos_drift_pct {drift:.3f}")
    print(f"ekf_wall_us_per_imu {best:.1f}  (wall clock: includes waiting for a core on a loaded machine)")
    print(f"ekf_us_per_imu {best_cpu:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
