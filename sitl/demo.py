"""The main job (``make demo``): model, analysis and the thesis's mission flown end to end, in process.

1. hover trim and linearisation of the Mars flight vehicle;
2. open-loop responses to cyclic steps (thesis Fig. 3);
3. stability margins of both controllers (Nichols charts);
4. the complex trajectory with the 10 m/s gust (thesis Figs. 9-12), flown by both controllers;
then a summary table.  Everything lands in ``--out`` (PNG plots, JSON results).
The two-process MAVLink SITL is a later issue; until it lands this is the end-to-end run.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from . import params as P
from .cliargs import ArgumentParser, seed


def main(argv=None) -> int:
    ap = ArgumentParser(prog="python -m sitl.demo", description=__doc__)
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--vehicle", default="ingenuity")
    ap.add_argument("--params", default=None, metavar="FILE",
                    help="parameter file (what analysis params/fit --out write) for the plant")
    ap.add_argument("--seed", type=seed, default=0)
    ap.add_argument("--scenario", default="complex-gust")
    args = ap.parse_args(argv)
    from autopilot.hover_model import HoverModelError

    from .analysis.trim import TrimError
    from .plant import PlantError
    from .scenarios.run import ScenarioError

    try:
        return _demo(args)
    except (P.ParamError, HoverModelError, TrimError, PlantError, ScenarioError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _demo(args) -> int:
    from autopilot.hover_model import HoverModel

    from .scenarios import NAMES

    if args.scenario not in NAMES:
        raise P.ParamError(f"unknown scenario {args.scenario!r}: choose one of {', '.join(NAMES)}")
    v, e = P.load(args.vehicle, params_file=args.params)
    model = HoverModel.load(args.vehicle)   # checks the vehicle has a shipped controller model
    sets = P.file_overrides(args.params, args.vehicle) if args.params else []
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    from autopilot.control.design.analysis import margins_report

    from .analysis import openloop as ol
    from .analysis.linearize import linearize
    from .analysis.trim import trim_hover
    from .scenarios.run import run_scenario

    tr = trim_hover(v, e).summary(v)
    lm = linearize(v, e)
    lm.save(out / "hover_model.json")
    print(f"trim ({args.vehicle}, rho {e.air_density} kg/m^3, g {e.gravity} m/s^2): "
          f"T_up {tr['thrust_upper_N']:.3f} N + T_low {tr['thrust_lower_N']:.3f} N = weight {tr['weight_N']:.3f} N, "
          f"ratio {tr['thrust_ratio']:.4f}, collectives {tr['collective_upper_deg']:.2f}/"
          f"{tr['collective_lower_deg']:.2f} deg, power {tr['power_W']:.0f} W")
    ev = lm.eigenvalues()
    print("hover modes (1/s): " + ", ".join(f"{z.real:+.3f}{z.imag:+.3f}j" for z in ev))
    res = ol.openloop(v, e)
    ol.plot(res, str(out / "openloop.png"))
    print(f"open-loop cyclic steps -> {out / 'openloop.png'}")
    summary = {"trim": tr, "margins": {}, "flights": {}}
    for c in ("baseline", "nonlinear"):
        rep = margins_report(model, c, plot_dir=out)
        summary["margins"][c] = rep
        worst_gm = min(r["gain_margin_db"] for r in rep["loops"].values())
        worst_pm = min(r["phase_margin_deg"] for r in rep["loops"].values())
        ml = rep["multiloop"]
        print(f"{c:9s} margins: worst loop GM {worst_gm:.1f} dB, PM {worst_pm:.1f} deg; multiloop disk "
              f"+-{ml['disk_gain_margin_db']:.1f} dB, +-{ml['disk_phase_margin_deg']:.1f} deg")
    print(f"\nflying {args.scenario} (seed {args.seed}) ...")
    rows = []
    for c in ("nonlinear", "baseline"):
        r = run_scenario(args.scenario, c, args.vehicle, args.seed, sets, plot_dir=str(out))
        r.pop("_log")
        summary["flights"][c] = r
        rows.append((c, r))
    hdr = f"{'controller':10s} {'stable':6s} {'rms err':>8s} {'max err':>8s} {'gust err':>8s} {'final':>7s} {'sat %':>6s} {'RTF':>5s}"
    print(hdr)
    for c, r in rows:
        ge = r["max_error_gust_m"]
        print(f"{c:10s} {str(r['stable']):6s} {r['rms_error_m']:8.3f} {r['max_error_m']:8.3f} "
              f"{(ge if ge is not None else math.nan):8.3f} {r['final_error_m']:7.3f} "
              f"{100 * r['saturation_fraction']:6.2f} {r['sim_time_s'] / r['wall_time_s']:5.1f}")
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str) + "\n")
    print(f"\nplots and summary.json in {out}/")
    return 0 if all(r["stable"] for _, r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
