"""``python -m autopilot.control.design margins --controller baseline|nonlinear [--plot DIR] --json``.

Loop-at-a-time margins (gain, phase, disk) of the six loops and the multiloop disk margin at the plant
input, on the shipped hover model with servo lag and one sample of delay.  ``--model FILE`` analyses another
linear model file (e.g. the 13-state one with flapping from ``sitl.analysis linearize --flapping``); the
controller is still the one tuned on the shipped model.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ...hover_model import HoverModel, HoverModelError
from ..base import ControllerError
from ..gains import GainError, override_gains
from ..registry import controller_names
from .analysis import gains_for, margins_report


class _Parser(argparse.ArgumentParser):
    """One-line usage errors (exit 2), like the other command-line tools."""

    def error(self, message: str):
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def main(argv=None) -> int:
    ap = _Parser(prog="python -m autopilot.control.design", description=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("margins", help="stability margins of every loop")
    p.add_argument("--controller", required=True)
    p.add_argument("--vehicle", default="ingenuity")
    p.add_argument("--model", default=None, help="linear model file to analyse (default: the shipped one)")
    p.add_argument("--plot", default=None, help="directory for Nichols charts (PNG)")
    p.add_argument("--gain", action="append", default=[], metavar="LOOP.FIELD=VALUE",
                   help="analyse with a gain changed, e.g. rate_rp.kp=20")
    p.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    try:
        if args.controller not in controller_names():
            raise ControllerError(f"unknown controller {args.controller!r}: choose one of "
                                  f"{', '.join(controller_names())}")
        model = HoverModel.load(args.vehicle)
        analysed = HoverModel.load(args.vehicle, args.model) if args.model else None
        if args.plot:
            Path(args.plot).mkdir(parents=True, exist_ok=True)
        gains = override_gains(gains_for(model, args.controller), args.gain)
        rep = margins_report(model, args.controller, gains=gains, plot_dir=args.plot, analysed=analysed)
    except (ControllerError, GainError, HoverModelError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(rep) if args.json else json.dumps(rep, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
