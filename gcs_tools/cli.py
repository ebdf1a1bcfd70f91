"""``mars-gcs``: ground-station tools for the Mars helicopter SITL, speaking only MAVLink.

    mars-gcs upload FILE          upload a mission (QGC WPL 110, QGC .plan, or MARS-GCS OFFSETS 1)
    mars-gcs download FILE        download the vehicle's mission (.plan by suffix, else QGC WPL 110)
    mars-gcs clear                clear the vehicle's mission
    mars-gcs arm | disarm [--force]
    mars-gcs mode NAME            AUTO GUIDED LOITER RTL LAND BRAKE
    mars-gcs takeoff ALT          GUIDED, arm, take off to ALT m above home
    mars-gcs land | rtl
    mars-gcs params list | get NAME | set NAME VALUE | save FILE
    mars-gcs monitor [--duration S]   live status line
    mars-gcs fly FILE [--timeout S]   upload, arm, AUTO, follow to landing, per-waypoint report
    mars-gcs plot LOG [--out DIR]     plot a flight log (.npz from scenarios, .tlog from the SITL or `fly --log`)

``--connect`` (default udpin:127.0.0.1:14550: listen where the SITL sends) and ``--json`` on every command.
Exit status: 0 done, 1 the vehicle refused or the mission failed, 2 bad input (file, argument, connection).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from .flightlog import FlightLogError

DEFAULT_CONNECT = "udpin:127.0.0.1:14550"


class _Parser(argparse.ArgumentParser):
    """One-line usage errors (exit 2), like the other command-line tools."""

    def error(self, message: str):
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def _parser() -> _Parser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--connect", default=DEFAULT_CONNECT,
                        help=f"MAVLink connection (default {DEFAULT_CONNECT})")
    common.add_argument("--json", action="store_true", help="machine-readable output")
    common.add_argument("--wait", type=float, default=15.0, help="seconds to wait for the vehicle (default 15)")
    common.add_argument("--signing-key", default=None, metavar="FILE",
                        help="MAVLink 2 signing: FILE holds the vehicle's 32-byte key as 64 hex characters")
    ap = _Parser(prog="mars-gcs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    p = sub.add_parser("upload", parents=[common], help="upload a mission file")
    p.add_argument("file")
    p = sub.add_parser("download", parents=[common], help="download the mission to a file")
    p.add_argument("file")
    sub.add_parser("clear", parents=[common], help="clear the mission")
    for name in ("arm", "disarm"):
        p = sub.add_parser(name, parents=[common], help=f"{name} the vehicle")
        p.add_argument("--force", action="store_true", help="skip the vehicle's checks (21196)")
    p = sub.add_parser("mode", parents=[common], help="change mode")
    p.add_argument("name")
    p = sub.add_parser("takeoff", parents=[common], help="GUIDED, arm and take off")
    p.add_argument("alt", type=float)
    sub.add_parser("land", parents=[common], help="land where it is")
    sub.add_parser("rtl", parents=[common], help="return to launch")
    p = sub.add_parser("params", parents=[common], help="list/get/set/save parameters")
    p.add_argument("action", choices=("list", "get", "set", "save"))
    p.add_argument("args", nargs="*")
    p = sub.add_parser("monitor", parents=[common], help="live status line")
    p.add_argument("--duration", type=float, default=math.inf, help="seconds (default: until Ctrl-C)")
    p = sub.add_parser("fly", parents=[common], help="fly a mission end to end")
    p.add_argument("file")
    p.add_argument("--timeout", type=float, default=900.0, help="wall-clock limit, s (default 900)")
    p.add_argument("--log", default=None, help="write a .tlog of the GCS link")
    p = sub.add_parser("plot", help="plot a flight log")
    p.add_argument("log")
    p.add_argument("--out", default=None, help="directory for the PNGs (default: beside the log)")
    p.add_argument("--json", action="store_true")
    return ap


def _out(args, obj: dict, text: str) -> None:
    print(json.dumps(obj) if args.json else text)


def _ack(args, what: str, ack) -> int:
    _out(args, {"command": what, "result": ack.name, "ok": ack.ok}, f"{what}: {ack.name}")
    return 0 if ack.ok else 1


def _plot(args) -> int:
    from .flightlog import FlightRecord
    from .plots import plot_flight

    path = Path(args.log)
    out = Path(args.out) if args.out else path.resolve().parent
    if path.suffix == ".tlog":
        from .telemetry import load_tlog, plot_telemetry

        paths = plot_telemetry(load_tlog(path), out, path.stem)
    else:
        paths = plot_flight(FlightRecord.load(path), out, path.stem)
    _out(args, {"plots": paths}, "\n".join(paths))
    return 0


def run(args) -> int:
    from . import fly as flymod
    from . import missionfile
    from .mav import Vehicle

    if args.cmd in ("upload",):
        m = missionfile.load(args.file)     # bad files fail before any traffic
    if args.cmd == "takeoff" and not (math.isfinite(args.alt) and args.alt > 0):     # ... and bad values too
        raise ValueError(f"takeoff altitude must be a positive number of metres, not {args.alt}")
    if args.cmd == "mode":
        from .mav import MODES

        if args.name.upper() not in MODES:
            raise ValueError(f"unknown mode {args.name.upper()!r}: one of {', '.join(MODES)}")
    log = getattr(args, "log", None)
    from .mav import read_signing_key

    key = read_signing_key(args.signing_key) if getattr(args, "signing_key", None) else None
    v = Vehicle(args.connect, log=log, signing_key=key).connect(args.wait)
    try:
        if args.cmd == "upload":
            if isinstance(m, missionfile.Offsets):
                m = m.to_items(v.home())
            m = m.renumbered()
            v.upload(m.items)
            _out(args, {"uploaded": len(m.items), "ok": True}, f"uploaded {len(m.items)} items")
            return 0
        if args.cmd == "download":
            items = v.download()
            missionfile.save(missionfile.Mission(items, home=v.home()), args.file)
            _out(args, {"downloaded": len(items), "file": args.file}, f"downloaded {len(items)} items to {args.file}")
            return 0
        if args.cmd == "clear":
            v.clear()
            _out(args, {"cleared": True}, "mission cleared")
            return 0
        if args.cmd in ("arm", "disarm"):
            return _ack(args, args.cmd, v.arm(args.cmd == "arm", args.force))
        if args.cmd == "mode":
            return _ack(args, f"mode {args.name.upper()}", v.set_mode(args.name))
        if args.cmd == "takeoff":
            for what, ack in (("mode GUIDED", lambda: v.set_mode("GUIDED")), ("arm", lambda: v.arm_when_ready()),
                              ("takeoff", lambda: v.command(22, 0, 0, 0, math.nan, math.nan, math.nan,
                                                            args.alt))):
                a = ack()
                if not a.ok:
                    return _ack(args, what, a)
            return _ack(args, f"takeoff {args.alt:g}", a)
        if args.cmd == "land":
            return _ack(args, "land", v.command(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan))
        if args.cmd == "rtl":
            return _ack(args, "rtl", v.command(20))
        if args.cmd == "params":
            return _params(args, v)
        if args.cmd == "monitor":
            return _monitor(args, v)
        if args.cmd == "fly":
            res = flymod.fly(v, args.file, args.timeout, progress=not args.json)
            if log:
                res["log"] = log
            _out(args, res, flymod.report(res))
            return 0 if res["ok"] else 1
    finally:
        v.close()
    return 2


def _params(args, v) -> int:
    a = args.args
    need = {"list": 0, "get": 1, "set": 2, "save": 1}[args.action]
    if len(a) != need:
        raise ValueError(f"params {args.action} takes {need} argument(s), got {len(a)}")
    if args.action == "get":
        val = v.param_get(a[0])
        _out(args, {a[0]: val}, f"{a[0]} = {val:g}")
    elif args.action == "set":
        try:
            value = float(a[1])
        except ValueError:
            raise ValueError(f"params set: {a[1]!r} is not a number") from None
        val = v.param_set(a[0], value)
        _out(args, {a[0]: val}, f"{a[0]} = {val:g}")
    else:
        ps = v.params()
        if args.action == "save":
            Path(a[0]).write_text("".join(f"{k},{val:.9g}\n" for k, val in ps.items()), encoding="utf-8")
            _out(args, {"saved": len(ps), "file": a[0]}, f"saved {len(ps)} parameters to {a[0]}")
        else:
            _out(args, ps, "\n".join(f"{k:<16} {val:.9g}" for k, val in ps.items()))
    return 0


def _monitor(args, v) -> int:
    end = time.monotonic() + args.duration
    try:
        while time.monotonic() < end:
            v.pump(0.5)
            lp, bs = v.last.get("LOCAL_POSITION_NED"), v.last.get("SYS_STATUS")
            hud = v.last.get("VFR_HUD")
            st = {"t_s": round(v.time_boot_s, 2), "mode": v.mode, "armed": v.armed, "landed_state": v.landed_state,
                  "ned_m": [round(lp.x, 2), round(lp.y, 2), round(lp.z, 2)] if lp else None,
                  "groundspeed_mps": round(hud.groundspeed, 2) if hud else None,
                  "battery_pct": bs.battery_remaining if bs else None, "mission_seq": v.current_seq,
                  "text": v.statustext[-1] if v.statustext else ""}
            if args.json:
                print(json.dumps(st), flush=True)
            else:
                ned = st["ned_m"] or ["-", "-", "-"]
                sys.stdout.write(f"\rt {st['t_s']:7.1f} s  {st['mode']:<7} {'ARMED' if st['armed'] else 'disarmed':<8} "
                                 f"N {ned[0]} E {ned[1]} D {ned[2]}  gs {st['groundspeed_mps']}  "
                                 f"batt {st['battery_pct']}%  wp {st['mission_seq']}  {st['text'][:40]}\033[K")
                sys.stdout.flush()
    except KeyboardInterrupt:
        pass
    if not args.json:
        print()
    return 0


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    from .mav import ConnectError, GcsError
    from .missionfile import MissionFileError

    try:
        if args.cmd == "plot":
            try:
                return _plot(args)
            except GcsError as exc:   # an unreadable log is bad input
                raise ValueError(str(exc)) from None
        return run(args)
    except (MissionFileError, ConnectError, FlightLogError, ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except GcsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
