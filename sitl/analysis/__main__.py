"""``python -m sitl.analysis`` -- trim, linearize, gap, fit, openloop, params.

Every command takes ``--vehicle``, ``--density`` and ``--set NAME=VALUE`` (any parameter of
``python -m sitl.analysis params``).  User errors print one line ``error: ...`` on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from .. import params as P
from ..cliargs import ArgumentParser
from ..jsonsafe import json_safe
from ..plant import PlantError
from .linear_model import LinearModel, ModelFileError
from .openloop import OpenLoopError
from .trim import TrimError


class CliError(Exception):
    pass


def _emit(obj, as_json: bool) -> None:
    obj = json_safe(obj)
    if as_json:
        print(json.dumps(obj))
    else:
        print(json.dumps(obj, indent=2))


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default="ingenuity", help="ingenuity | demonstrator")
    p.add_argument("--params", default=None, metavar="FILE",
                   help="parameter file (what params/fit --out write); --density and --set apply on top")
    p.add_argument("--density", type=float, default=None, help="air density at home (kg/m^3)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a parameter (SI units, radians); repeatable")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(prog="python -m sitl.analysis", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("trim", help="hover trim")
    _common(p)
    p = sub.add_parser("linearize", help="linear hover model M xdot = F x + G u")
    _common(p)
    p.add_argument("--out", help="write the model file here")
    p.add_argument("--flapping", action="store_true", help="keep the four flapping states (13 states)")
    p = sub.add_parser("gap", help="gap metric and nu-gap between two model files")
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--json", action="store_true")
    p = sub.add_parser("fit", help="fit uncertain parameters to an identified hover model file")
    p.add_argument("identified")
    _common(p)
    p.add_argument("--fit", default=None, metavar="A,B,C",
                   help="comma-separated parameter names to fit (default: the uncertain set)")
    p.add_argument("--out", help="write the fitted parameters (parameter file) here")
    p = sub.add_parser("openloop", help="open-loop responses to cyclic steps (thesis Fig. 3)")
    _common(p)
    p.add_argument("--plot", help="PNG file")
    p.add_argument("--step-deg", type=float, default=1.0)
    p.add_argument("--duration", type=float, default=1.0)
    p.add_argument("--data", help="write the full time histories (JSON) here")
    p = sub.add_parser("params", help="list every vehicle and environment parameter")
    _common(p)
    p.add_argument("--out", help="also save the parameter values to this file")
    return ap


def _load(args):
    return P.load(args.vehicle, args.set, args.density, args.params)


def _models_comparable(a: LinearModel, b: LinearModel, pa: str, pb: str) -> None:
    if a.G.shape != b.G.shape:
        raise CliError(f"models differ in size: {pa} has {a.G.shape[0]} states x {a.G.shape[1]} inputs, "
                       f"{pb} has {b.G.shape[0]} x {b.G.shape[1]}")
    for what, x, y in (("states", a.states, b.states), ("inputs", a.inputs, b.inputs)):
        if list(x) != list(y):
            diff = [(i, p, q) for i, (p, q) in enumerate(zip(x, y, strict=True)) if p != q]
            i, p, q = diff[0]
            raise CliError(f"models differ in their {what}: {pa} has {p!r} where {pb} has {q!r} "
                           f"(position {i}); the gap compares like with like")


def run(args) -> None:
    if args.cmd == "params":
        v, e = _load(args)
        if args.out:
            P.save(args.out, v, e)
        _emit(P.describe(v, e, args.vehicle), args.json)
    elif args.cmd == "trim":
        from .trim import trim_hover

        v, e = _load(args)
        _emit(trim_hover(v, e).summary(v), args.json)
    elif args.cmd == "linearize":
        from .linearize import linearize

        v, e = _load(args)
        lm = linearize(v, e, flapping=args.flapping)
        lm.meta["vehicle"] = args.vehicle
        if args.out:
            lm.save(args.out)
        _emit(lm.to_dict(), args.json)
    elif args.cmd == "gap":
        a, b = LinearModel.load(args.a), LinearModel.load(args.b)
        from .gap import gap_metrics

        _models_comparable(a, b, args.a, args.b)
        try:
            g, nu = gap_metrics(a.ss(), b.ss())
        except ValueError as exc:   # e.g. no coprime factorisation of a badly scaled model
            raise CliError(f"gap: {exc}") from None
        _emit({"gap": g, "nugap": nu}, args.json)
    elif args.cmd == "fit":
        from .fit import DEFAULT_FIT_PARAMS, fit

        v, e = _load(args)
        ident = LinearModel.load(args.identified)
        names = [s.strip() for s in args.fit.split(",")] if args.fit else list(DEFAULT_FIT_PARAMS)
        try:
            res = fit(ident, v, e, names)
        except (P.ParamError, ModelFileError):
            raise
        except ValueError as exc:   # numerical failure on a strange identified model
            raise CliError(f"fit: {exc}") from None
        if args.out:
            P.save(args.out, res.vehicle, e)
        _emit(res.summary(), args.json)
    elif args.cmd == "openloop":
        from . import openloop as ol

        v, e = _load(args)
        ol.check_request(v, args.step_deg, args.duration)
        res = ol.openloop(v, e, step_deg=args.step_deg, duration=args.duration)
        if args.plot:
            ol.plot(res, args.plot)
        if args.data:
            with open(args.data, "w") as fh:
                json.dump(res, fh)
        out = {"step_deg": args.step_deg, "metrics": ol.metrics(res), "plot": args.plot, "data": args.data}
        if args.json and not args.data:
            out["responses"] = res
        _emit(out, args.json)


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        run(args)
    except (P.ParamError, ModelFileError, TrimError, PlantError, CliError, OpenLoopError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
