"""Controller step cost: the compiled controllers against the pure-Python reference.

``python bench/controller.py [--steps N] [--repeat R]`` flies nothing: it replays N recorded-like control steps
(a hover-steps flight's states and setpoints, generated once on the plant) through each controller and
prints the per-step wall time in microseconds (best of R repeats), the first-call cost of the kernels (load
from numba's on-disk cache, or compilation when the cache is cold), and as its last line
``controller_speedup <ratio>``: the reference's total step time over the compiled one's (both controllers).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autopilot.control.base import Setpoint, VehicleState  # noqa: E402
from autopilot.hover_model import HoverModel  # noqa: E402

DT = 0.002


def _inputs(n: int) -> list[tuple[VehicleState, Setpoint]]:
    """n (state, setpoint) pairs along a slow manoeuvre near hover (deterministic)."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        t = i * DT
        q = np.array([1.0, 0.02 * np.sin(t), 0.02 * np.cos(0.7 * t), 0.1 * np.sin(0.1 * t)])
        q /= np.linalg.norm(q)
        st = VehicleState(position=np.array([0.3 * np.sin(0.2 * t), 0.2, -3.0]) + 1e-3 * rng.normal(size=3),
                          velocity=np.array([0.06 * np.cos(0.2 * t), 0.0, 0.01]), quaternion=q,
                          rates=0.05 * rng.normal(size=3))
        sp = Setpoint(position=np.array([1.0, 0.0, -3.5]), yaw=0.2)
        out.append((st, sp))
    return out


def time_steps(ctrl, inputs, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        ctrl.reset()
        t0 = time.perf_counter()
        for st, sp in inputs:
            ctrl.step(st, sp, DT)
        best = min(best, time.perf_counter() - t0)
    return best / len(inputs) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000, help="control steps per repeat (default 5000)")
    ap.add_argument("--repeat", type=int, default=5, help="repeats, best taken (default 5)")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.repeat < 1:
        ap.error("--steps and --repeat must be positive")

    t0 = time.perf_counter()
    from autopilot.control import kernels  # noqa: F401  (numba dispatchers; compiled on first call)
    from autopilot.control.reference import ReferenceBaseline, ReferenceNonlinear
    from autopilot.control.registry import make_controller
    from autopilot.control.tuning_defaults import default_gains

    model = HoverModel.load("ingenuity")
    gains = {name: default_gains(name) for name in ("nonlinear", "baseline")}
    t_import = time.perf_counter() - t0
    inputs = _inputs(args.steps)
    fast, first = {}, {}
    for name in ("nonlinear", "baseline"):
        ctrl = make_controller(name, model, gains[name])
        t1 = time.perf_counter()
        ctrl.step(*inputs[0], DT)  # first call: kernel from cache (or compiled)
        first[name] = time.perf_counter() - t1
        fast[name] = ctrl
    ref = {"nonlinear": ReferenceNonlinear(model, gains["nonlinear"]),
           "baseline": ReferenceBaseline(model, gains["baseline"])}
    print(f"import + gains: {t_import:.2f} s")
    us_fast, us_ref = {}, {}
    for name in ("nonlinear", "baseline"):
        us_fast[name] = time_steps(fast[name], inputs, args.repeat)
        us_ref[name] = time_steps(ref[name], inputs, args.repeat)
        print(f"{name:9s}  compiled {us_fast[name]:7.2f} us/step   reference {us_ref[name]:7.2f} us/step   "
              f"first call {first[name] * 1e3:8.1f} ms")
    ratio = sum(us_ref.values()) / sum(us_fast.values())
    print(f"controller_speedup {ratio:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
