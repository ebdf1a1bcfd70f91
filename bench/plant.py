"""Plant speed: simulated seconds per wall-clock second at the physics rate (1000 Hz).

Hover near trim with small cyclic inputs (sinusoids of 0.2 deg) for 60 s simulated, free flight, still
air, the production code path (``Plant.step``).  Open-loop hover is unstable (the pendulum modes), so a
minimal attitude/altitude feedback of a few scalar operations keeps the vehicle hovering; its cost is
counted against the plant (the figure is conservative).  The last line is ``plant_rtf <ratio>``.

``measure(seconds)`` is also the *reference workload* of ``bench/realtime.py`` and ``bench/campaign.py``: timed
in the same run as their figures, it says how fast this machine was at that moment (a loaded or throttled
machine slows both), so figures from different machines or loads compare by their ratio to it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sitl import params  # noqa: E402
from sitl.analysis.trim import trim_hover  # noqa: E402
from sitl.plant import Plant  # noqa: E402


def measure(seconds: float = 10.0, rate: int = 1000) -> tuple[float, np.ndarray, float]:
    """-> (wall s, final state, CPU s) of ``seconds`` simulated near hover at ``rate`` Hz (kernels loaded
    first, outside the timing)."""
    v, e = params.load()
    tr = trim_hover(v, e)
    plant = Plant(v, e)
    dt = 1.0 / rate
    x = plant.hover_state(20.0, tr)
    buf = np.empty_like(x)
    plant.step(x, tr.u, 0.0, dt, buf)  # compile / load the cached machine code outside the timing
    bufs = (np.empty_like(x), np.empty_like(x))
    n = int(round(seconds * rate))
    amp = math.radians(0.2)
    u = tr.u.copy()
    c0 = time.process_time()
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        # small-angle attitude from the quaternion, PD to level; PD on altitude
        u[1] = tr.u[1] + amp * math.sin(2.0 * t) - 0.066 * 2.0 * x[4] - 0.0155 * x[10]
        u[2] = tr.u[2] + amp * math.sin(1.3 * t + 0.5) - 0.066 * 2.0 * x[5] - 0.0155 * x[11]
        u[0] = tr.u[0] + 0.043 * (x[2] + 20.0) + 0.06 * x[9]
        x = plant.step(x, u, t, dt, bufs[k % 2])
    return time.perf_counter() - t0, x, time.process_time() - c0


def reference(seconds: float = 10.0) -> float:
    """The reference workload's figure: plant_rtf over ``seconds`` simulated."""
    return seconds / measure(seconds)[0]


def reference_both(seconds: float = 10.0) -> tuple[float, float]:
    """-> (plant_rtf on the wall clock, on this process's CPU time) of one reference run: the wall figure goes
    beside wall figures, the CPU one beside CPU figures (a loaded machine stretches the wall much more)."""
    wall, _, cpu = measure(seconds)
    return seconds / wall, seconds / max(cpu, 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=int, default=1000)
    args = ap.parse_args()
    load = os.getloadavg()[0]
    wall, x, _ = measure(args.seconds, args.rate)
    print(f"simulated {args.seconds:g} s at {args.rate} Hz in {wall:.3f} s wall; final altitude {-x[2]:.2f} m, "
          f"position n {x[0]:.2f} e {x[1]:.2f} m; load {load:.1f} on {os.cpu_count()} cores")
    print(f"plant_rtf {args.seconds / wall:.1f}")


if __name__ == "__main__":
    main()
