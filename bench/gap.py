"""Gap-metric cost on the 9-state, 4-input hover models: wall time of ``nugap`` and ``gap`` (best of R).

``python bench/gap.py [--repeat R]`` compares the shipped ``ingenuity_hover.json`` with
``demonstrator_hover.json`` (both 9 states, 4 inputs: what ``python -m sitl.analysis gap`` is used on) and
prints both values, then ``nugap_s <s>`` and, as its last line, ``gap_s <s>``.  The tests check the work these
calls do (Riccati solves, Hamiltonian iterations, frequency points: ``tests/test_gap.py``), not the time; the
time is this figure's (the old in-test limits were 0.2 s and 1.0 s).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from autopilot.hover_model import shipped_path  # noqa: E402
from sitl.analysis.gap import gap, nugap  # noqa: E402
from sitl.analysis.linear_model import LinearModel  # noqa: E402
from sitl.cliargs import ArgumentParser  # noqa: E402


def best_of(repeat: int, fun, *args) -> tuple[float, float]:
    """(value, best wall time in s) of ``fun(*args)`` over ``repeat`` calls after one warm-up call."""
    value = fun(*args)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fun(*args)
        best = min(best, time.perf_counter() - t0)
    return value, best


def main(argv=None) -> int:
    ap = ArgumentParser(prog="bench/gap.py", description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed calls of each, best taken (default 5)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    a, b = (LinearModel.load(shipped_path(v)).ss() for v in ("ingenuity", "demonstrator"))
    nu, t_nu = best_of(args.repeat, nugap, a, b)
    g, t_g = best_of(args.repeat, gap, a, b)
    print(f"ingenuity vs demonstrator hover models ({a[0].shape[0]} states, {a[1].shape[1]} inputs): "
          f"nugap {nu:.6f}, gap {g:.6f}")
    print(f"nugap_s {t_nu:.4f}")
    print(f"gap_s {t_g:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
