"""Robustness sweep: the thesis's density x inertia grid, flown as campaigns through the campaign engine
(``sitl.campaign``: one way to sweep), checked against the off-nominal targets.

The grid is data, shipped as campaign files (``sampling = "grid"``, ``choice`` dispersions):

* ``campaigns/robustness-grid.toml``        complex-gust (the thesis trajectory with the 10 m/s gust);
* ``campaigns/robustness-grid-steps.toml``  hover-steps (the step responses);

each: air density {0.0145, 0.0165, 0.0185} kg/m^3 (the design range and its centre) x roll/pitch inertia
scale {0.8, 1.0, 1.2} x yaw inertia scale {0.8, 1.0, 1.2} = 27 cells.  Only the *plant* changes; the
controller keeps the shipped nominal hover model and gains, so a density error shows up as a wrong
hover-collective feed-forward (the integrators must take it up) and an inertia error as a wrong rate-loop
gain (tau_c = J_nominal alpha).

``--cases`` picks the cells: ``grid`` all 27; ``bench`` (default) the 11 of the old fixed sweep -- equal
scales at every density, and roll/pitch x1.2 with yaw x0.8 and the reverse at 0.0165; ``rest`` the other
16; ``quick`` the four (density, equal scale) corners and the nominal cell.

Targets off nominal (``TARGETS``): the thesis's nominal figures must hold over the whole envelope --

* hover-steps: stable, overshoot <= 15 % and 2 % settling <= 8 s on every axis, no saturation, final
  error < 2 cm;
* complex-gust: stable and landed, rms error <= 0.15 m, error in the gust <= 0.5 m, final error <= 0.1 m.

One table per file, one row per cell; then ``robustness_worst_settling_s`` (hover-steps),
``robustness_stable <k>/<n>``, ``robustness_targets <k>/<n>`` and, last, ``robustness_worst_rms <m> m
(<cell>)`` (complex-gust, else every file).  Exit status 1 if any cell is unstable, fails to run or misses
a target; 2 on bad input (one line).

    python bench/robustness.py                       # 11 cells of both grids, 2 workers
    python bench/robustness.py --cases grid --out out/robustness   # all 27 cells, results and plots kept
"""

from __future__ import annotations

import math
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from sitl import params as P
from sitl.campaign import CampaignError, Engine, load_campaign, run_campaign
from sitl.cliargs import ArgumentParser

ROOT = Path(__file__).resolve().parents[1]
GRID_FILES = (ROOT / "campaigns" / "robustness-grid-steps.toml", ROOT / "campaigns" / "robustness-grid.toml")
DENSITIES = (0.0145, 0.0165, 0.0185)      # kg/m^3
INERTIA_SCALES = (0.8, 1.0, 1.2)
NOMINAL_DENSITY = 0.0165
MIXED = ((1.2, 0.8), (0.8, 1.2))          # (roll/pitch scale, yaw scale) of the old sweep, at nominal density
CASE_SETS = ("bench", "grid", "quick", "rest")


@dataclass(frozen=True)
class Case:
    """One grid cell: the plant's air density and its inertia scales (the controller stays nominal)."""

    density: float        # kg/m^3
    scale_rp: float       # on inertia_xx and inertia_yy
    scale_yaw: float      # on inertia_zz

    @property
    def label(self) -> str:
        if self.scale_rp == self.scale_yaw:
            return f"rho={self.density:.4f} I*{self.scale_rp:g}"
        return f"rho={self.density:.4f} Ixy*{self.scale_rp:g} Izz*{self.scale_yaw:g}"

    def sets(self, vehicle: str = "ingenuity") -> list[str]:
        """``NAME=VALUE`` plant overrides (inertias scaled from the preset's), as ``--set`` takes them."""
        v, _ = P.preset(vehicle)
        return [
            f"air_density={self.density!r}",
            f"inertia_xx={v.inertia_xx * self.scale_rp!r}",
            f"inertia_yy={v.inertia_yy * self.scale_rp!r}",
            f"inertia_zz={v.inertia_zz * self.scale_yaw!r}",
        ]


def case_of(camp, values: dict) -> Case:
    """The cell a run of a grid campaign flies (its drawn values back to density and scales)."""
    nom = dict(camp.nominal)
    return Case(round(values["air_density"], 6), round(values["inertia_xx"] / nom["inertia_xx"], 6),
                round(values["inertia_zz"] / nom["inertia_zz"], 6))


def full_cases() -> list[Case]:
    grid = [Case(d, s, s) for d in DENSITIES for s in INERTIA_SCALES]
    return grid + [Case(NOMINAL_DENSITY, rp, yaw) for rp, yaw in MIXED]


def quick_cases() -> list[Case]:
    lo, hi = DENSITIES[0], DENSITIES[-1]
    s_lo, s_hi = INERTIA_SCALES[0], INERTIA_SCALES[-1]
    corners = [Case(d, s, s) for d in (lo, hi) for s in (s_lo, s_hi)]
    return [Case(NOMINAL_DENSITY, 1.0, 1.0), *corners]


def grid_cases() -> list[Case]:
    return [Case(d, rp, yaw) for d in DENSITIES for rp in INERTIA_SCALES for yaw in INERTIA_SCALES]


def select(camp, which) -> list[int]:
    """Run indices of the grid campaign ``camp`` that fly the cells of ``which`` (bench|grid|rest|quick, or a
    list of ``Case``: the tests fly a subset)."""
    if isinstance(which, str) and which not in CASE_SETS:
        raise CampaignError(f"--cases must be one of {', '.join(CASE_SETS)}, got {which!r}")
    need = ("air_density", "inertia_xx", "inertia_yy", "inertia_zz")
    if camp.sampling != "grid" or sorted(camp.names) != sorted(need):
        raise CampaignError(f"{camp.source}: not the robustness grid (a grid campaign dispersing exactly "
                            f"{', '.join(need)})")
    cells = {}
    for i in range(camp.runs):
        v = camp.values(i)
        c = case_of(camp, v)
        if sorted(camp.sets(v)) != sorted([*(f"{k}={x!r}" for k, x in camp.fixed), *c.sets(camp.vehicle)]):
            raise CampaignError(f"{camp.source}: not the robustness grid (run {i} flies {v})")
        cells[c] = i
    if not isinstance(which, str):
        want = list(which)
    elif which == "rest":
        want = [c for c in grid_cases() if c not in set(full_cases())]
    else:
        want = {"bench": full_cases, "grid": grid_cases, "quick": quick_cases}[which]()
    missing = [c.label for c in want if c not in cells]
    if missing:
        raise CampaignError(f"{camp.source}: not the robustness grid (no cell {missing[0]})")
    return sorted(cells[c] for c in want)


# --------------------------------------------------------------------------- targets

@dataclass(frozen=True)
class Targets:
    """Off-nominal acceptance figures of one scenario (None: not checked)."""

    max_overshoot_pct: float | None = None    # % of each move, every axis
    max_settling_s: float | None = None       # s, 2 % band, every axis
    max_rms_m: float | None = None            # m, position error over the run
    max_gust_m: float | None = None           # m, largest error in the 10 s after the gust starts
    max_final_m: float | None = None          # m, at the end of the run
    max_saturation: float | None = None       # fraction of control steps with an actuator at a limit
    landed: bool = False                      # the run must end landed


TARGETS = {
    "hover-steps": Targets(max_overshoot_pct=15.0, max_settling_s=8.0, max_final_m=0.02, max_saturation=0.0),
    "complex-gust": Targets(max_rms_m=0.15, max_gust_m=0.5, max_final_m=0.1, landed=True),
}


def worst_axis(metrics: dict, key: str) -> tuple[str | None, float | None]:
    """(axis, value) of the largest ``key.<axis>`` metric that is not None (the axes that moved)."""
    vals = {k.split(".", 1)[1]: v for k, v in metrics.items() if k.startswith(key + ".") and v is not None}
    if not vals:
        return None, None
    ax = max(vals, key=vals.get)
    return ax, vals[ax]


def target_failures(run: dict, scenario: str) -> list[str]:
    """What a campaign run (``{stable, error, metrics}``, flattened metrics) misses of its scenario's targets
    (empty: all met; a run that failed misses them all, with its reason)."""
    if run.get("error") or not run.get("stable"):
        return [run.get("error") or "unstable"]
    tg = TARGETS.get(scenario)
    if tg is None:
        return []
    m = run.get("metrics") or {}
    out = []
    for key, limit, unit in (("overshoot_pct", tg.max_overshoot_pct, "%"),
                             ("settling_time_s", tg.max_settling_s, "s")):
        if limit is not None:
            ax, v = worst_axis(m, key)
            if v is None or not v <= limit:
                out.append(f"{key} {v} ({ax}) > {limit} {unit}")
    for key, limit in (("rms_error_m", tg.max_rms_m), ("max_error_gust_m", tg.max_gust_m),
                       ("final_error_m", tg.max_final_m), ("saturation_fraction", tg.max_saturation)):
        if limit is not None:
            v = m.get(key)
            if v is None or not v <= limit:
                out.append(f"{key} {v} > {limit}")
    if tg.landed and m.get("landed") is not True:
        out.append("did not land")
    return out


# --------------------------------------------------------------------------- the sweep

def sweep(files=GRID_FILES, which="bench", workers: int | None = 2, scheduler: str | None = None,
          out: str | Path | None = None, progress: bool = False, plots: bool = False) -> dict[str, list[dict]]:
    """Fly the ``which`` cells of every grid file through the campaign engine; {scenario: runs in index
    order}, each run the campaign's ``{index, seed, values, metrics, stable, error}`` plus ``case``,
    ``scenario`` and ``target_failures``.  ``out``: keep each file's results (DIR/<file stem>), else a
    temporary directory."""
    camps = [load_campaign(f) for f in files]
    scen = [c.scenario for c in camps]
    if len(set(scen)) != len(scen):
        raise CampaignError(f"two grid files fly the same scenario ({', '.join(scen)})")
    picks = [select(c, which) for c in camps]  # all checked before anything flies
    eng = Engine.choose(workers, scheduler)
    res: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory(prefix="robustness-") as tmp:
        for camp, idx in zip(camps, picks, strict=True):
            d = Path(out if out is not None else tmp) / Path(camp.source).stem
            r = run_campaign(camp, d, engine=eng, progress=progress, plots=plots, indices=idx)
            runs = []
            for run in r["runs"]:
                run = dict(run, case=case_of(camp, run["values"]), scenario=camp.scenario)
                run["target_failures"] = target_failures(run, camp.scenario)
                runs.append(run)
            res[camp.scenario] = runs
    return res


def summary(runs: list[dict]) -> tuple[int, int, dict | None]:
    """(stable count, run count, the run with the largest rms error among those that have one)."""
    k = sum(1 for r in runs if r["stable"] and not r["error"])
    with_rms = [r for r in runs if isinstance(r["metrics"].get("rms_error_m"), float)]
    worst = max(with_rms, key=lambda r: r["metrics"]["rms_error_m"]) if with_rms else None
    return k, len(runs), worst


def _fmt(x, spec: str) -> str:
    width = int(spec.split(".")[0])
    if x is None:
        return "-".rjust(width)
    if isinstance(x, float) and math.isinf(x):
        return "inf".rjust(width)
    return format(x, spec)


HEADER = (f"{'density':>8s} {'I_xy':>5s} {'I_zz':>5s} {'stable':>6s} {'rms_m':>7s} {'gust_max_m':>10s} "
          f"{'final_m':>8s} {'max_os_%':>10s} {'max_ts_s':>10s} {'sat_frac':>8s}")


def row(run: dict) -> str:
    c: Case = run["case"]
    m = run["metrics"]
    os_ax, os_v = worst_axis(m, "overshoot_pct")
    ts_ax, ts_v = worst_axis(m, "settling_time_s")
    os_txt = "-" if os_v is None else f"{os_v:.2f}({os_ax})"
    ts_txt = "-" if ts_v is None else (f"inf({ts_ax})" if math.isinf(ts_v) else f"{ts_v:.2f}({ts_ax})")
    ok = run["stable"] and not run["error"]
    line = (f"{c.density:8.4f} {c.scale_rp:5.2f} {c.scale_yaw:5.2f} {'yes' if ok else 'NO':>6s} "
            f"{_fmt(m.get('rms_error_m'), '7.3f')} {_fmt(m.get('max_error_gust_m'), '10.3f')} "
            f"{_fmt(m.get('final_error_m'), '8.4f')} {os_txt:>10s} {ts_txt:>10s} "
            f"{_fmt(m.get('saturation_fraction'), '8.4f')}")
    if run["target_failures"]:
        line += f"  misses: {'; '.join(run['target_failures'])}"
    return line


def main(argv=None) -> int:
    ap = ArgumentParser(prog="bench/robustness.py", description=__doc__)
    ap.add_argument("files", nargs="*", metavar="FILE",
                    help="grid campaign files (default: campaigns/robustness-grid-steps.toml and "
                         "campaigns/robustness-grid.toml)")
    ap.add_argument("--cases", default="bench", choices=CASE_SETS,
                    help="bench: the 11 cells of the old sweep (default); grid: all 27; rest: the 16 "
                         "not in bench; quick: 5")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scheduler", default=None, metavar="local|ADDRESS", help="fly on Dask (as the campaign CLI)")
    ap.add_argument("--out", default=None, metavar="DIR",
                    help="keep the results (and plots) in DIR/<file stem>; runs already there are not flown again")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    files = [Path(f) for f in args.files] or list(GRID_FILES)
    try:
        res = sweep(files, args.cases, args.workers, args.scheduler, args.out, progress=not args.quiet,
                    plots=args.out is not None)
    except CampaignError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"\ninterrupted: {exc}", file=sys.stderr)
        return 130
    every = [r for runs in res.values() for r in runs]
    for scenario, runs in res.items():
        print(f"robustness sweep: {scenario}, nonlinear controller nominal, plant off-nominal, "
              f"{len(runs)} cells ({args.cases})")
        print(HEADER)
        for r in runs:
            print(row(r))
    steps = [r for r in res.get("hover-steps", []) if r["stable"] and not r["error"]]
    if steps:
        ts = [(worst_axis(r["metrics"], "settling_time_s"), r) for r in steps]
        (ax, v), r = max(ts, key=lambda t: -1.0 if t[0][1] is None else t[0][1])
        print(f"robustness_worst_settling_s {_fmt(v, '4.2f').strip()} s ({ax}, {r['case'].label}; "
              f"target <= {TARGETS['hover-steps'].max_settling_s:g} s)")
    k, n, _ = summary(every)
    met = sum(1 for r in every if not r["target_failures"])
    print(f"robustness_stable {k}/{n}")
    print(f"robustness_targets {met}/{n}")
    rms_pool = res.get("complex-gust") or every
    _, _, worst = summary(rms_pool)
    if worst is not None:
        print(f"robustness_worst_rms {worst['metrics']['rms_error_m']:.3f} m ({worst['scenario']}, "
              f"{worst['case'].label})")
    else:
        print("robustness_worst_rms - (no cell produced metrics)")
    if met != n:
        bad = ", ".join(f"{r['scenario']} {r['case'].label}" for r in every if r["target_failures"])
        print(f"FAIL: {n - met} cell(s) unstable, failed or missing a target: {bad}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
