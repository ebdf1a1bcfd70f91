"""Sensor-suite cost per control tick (500 Hz): ``SensorSuite.sample`` over a hovering, slowly moving state.

Two figures: ``sample_from`` (the caller hands over the model's derivative, the suite's own cost) and
``sample`` (the suite evaluates ``model.derivatives`` itself with the plant's wind and density).  The
state moves (position, attitude, rates change each tick) so the camera's geometry and every branch run; the
wall time is averaged over ``--seconds`` simulated seconds.  The last line is ``sensors_us_per_tick <value>``:
the ``sample`` figure (derivative included: what ``sitl.runner`` calls today), the conservative one.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from sitl import model, params
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant, euler_to_quat
from sitl.sensors import SensorParams, SensorSuite


def _states(plant: Plant, trim, n: int, rate: int) -> np.ndarray:
    x0 = plant.hover_state(5.0, trim)
    xs = np.repeat(x0[None, :], n, axis=0)
    t = np.arange(n) / rate
    xs[:, 0] = 2.0 * np.sin(0.3 * t)
    xs[:, 2] = -5.0 - np.sin(0.2 * t)
    for i in range(n):
        xs[i, 3:7] = euler_to_quat(0.05 * math.sin(1.1 * t[i]), 0.04 * math.cos(0.9 * t[i]), 0.1 * t[i])
    xs[:, 7] = 1.0
    xs[:, 10] = 0.05 * np.cos(1.1 * t)
    xs[:, 11] = -0.04 * np.sin(0.9 * t)
    xs[:, 12] = 0.1
    return xs


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    v, e = params.load()
    plant = Plant(v, e)
    tr = trim_hover(v, e)
    rate = 500
    n = int(round(args.seconds * rate))
    xs = _states(plant, tr, n, rate)
    xdot, aux = np.empty(model.NX), np.empty(model.NAUX)
    model.derivatives(xs[0], tr.u, np.zeros(3), plant.density(xs[0]), plant.consts, xdot, aux)
    suite = SensorSuite(SensorParams(), 0, v)
    for k in range(100):  # compile / load cached machine code outside the timing
        suite.sample(k, k * 2000, xs[k], plant)
        suite.truth(k * 2000, xs[k])
    suite = SensorSuite(SensorParams(), 0, v)
    count = 0
    t0 = time.perf_counter()
    for k in range(n):
        count += len(suite.sample_from(k, k * 2000, xs[k], xdot, aux))
    us_from = (time.perf_counter() - t0) / n * 1e6
    suite = SensorSuite(SensorParams(), 0, v)
    t0 = time.perf_counter()
    for k in range(n):
        suite.sample(k, k * 2000, xs[k], plant)
    us_plant = (time.perf_counter() - t0) / n * 1e6
    t0 = time.perf_counter()
    for k in range(n):
        suite.truth(k * 2000, xs[k])
    us_truth = (time.perf_counter() - t0) / n * 1e6
    print(f"{n} ticks, {count} samples; sample_from {us_from:.2f} us/tick, sample (with derivative) "
          f"{us_plant:.2f} us/tick, truth {us_truth:.2f} us/call")
    print(f"sensors_us_per_tick {us_plant:.2f}")


if __name__ == "__main__":
    main()
