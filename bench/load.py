"""Load benchmark (issue 14, item 7): several vehicles flown at once by their own clients, one ground station
asking every stream at its maximum, optional busy processes; prints the figures.

    python bench/load.py [--vehicles 4] [--speedup 1] [--busy 2] [--instance 0] [--mission square|short]
                         [--clients pymavlink-max,mars-gcs,pymavlink,mars-gcs] [--rt-priority N] [--json]

Vehicle k is ``mars-sitl --instance N+k --speedup X --log DIR`` (simulator tcp:4560+N+k, telemetry
udp:14550+10(N+k), sysid 1+N+k: the documented numbering, N = 0 by default) and is flown by its own client
(in turn from ``--clients``): ``pymavlink`` (this script's own client, a subprocess: GCS heartbeats at 1 Hz,
mission upload, arm, AUTO, follow to landed and disarmed), ``pymavlink-max`` (the same, first asking every
message the endpoint streams at its fastest: SET_MESSAGE_INTERVAL 1 us for each, then REQUEST_DATA_STREAM ALL at
65 535 Hz; then GET_MESSAGE_INTERVAL reads what is in force), or ``mars-gcs`` (``mars-gcs fly FILE --json --log
...``).  Each vehicle gets its own mission (the square or a short hop shifted k m east), so a client that saw
another vehicle's mission would report the wrong waypoints.  ``--busy B`` first starts B ``python -c "while
True: pass"`` children (one per core: "no false link loss on a loaded machine"; ordinary processes even when the
bench runs under ``chrt -f``), stopped by their pids at the end.  ``--rt-priority N`` runs each vehicle as
``mars-sitl --rt-priority N`` (its two processes under SCHED_FIFO once warmed up; needs CAP_SYS_NICE): the
clients and the busy loops stay ordinary processes.

Figures, per vehicle and in all:
- ``missed_periods`` / ``periods`` and ``max_late_ms`` from the simulator's record (``DIR/sitl.json``; the
  pacer's definition, ``sitl.hil.Pacer``: a period is one lockstep control tick, 2 ms of simulation time, missed
  when tick k+1 could not be released at its wall deadline), over the whole run and over the mission alone
  (from arming to disarm, from the record's ``overrun_log``);
- telemetry latency (the pymavlink clients): Unix time of receipt of ATTITUDE and LOCAL_POSITION_NED minus the
  wall deadline of the tick they were built from (``wall0_unix_s + time_boot_ms / X`` from the record): the
  pacer's release of that tick's sensors, the autopilot's step, the GCS send, the client's receipt; p50 / p95 /
  max (meaningful at ``--speedup`` > 0);
- the autopilot's own step (``autopilot.hil_link``: wall time from a tick's arrival to its answer): the
  steps longer than one control period and the longest;
- link losses: GCS link lost (STATUSTEXT "GCS link lost" seen by the client) and HIL link lost (the
  launcher's output);
- crosstalk: the sysids each client heard (only its own vehicle's is a pass), the waypoints it saw reached
  (exactly its own mission's);
- CPU: the vehicle's two processes' CPU seconds per simulated second (``cpu_per_sim_s``; the sum over the
  vehicles is the number of cores real time needs, whatever else runs);
- machine load: the 1-min load average before, during (at the end of the missions) and after, the cores.

Exit status 0 when every vehicle's mission was flown without link loss or crosstalk, 1 otherwise, 2 on a bad
argument.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

CLIENTS = ("pymavlink", "pymavlink-max", "mars-gcs")
AUTO = 3
TOL_M = 0.5
# missions: (take-off height, [(north, east, height above home), ...]); vehicle k flies it shifted k m east
MISSIONS = {"short": (2.0, [(2.0, 0.0, 2.0)]),
            "square": (3.0, [(5.0, 0.0, 3.0), (5.0, 5.0, 4.0), (0.0, 5.0, 4.0), (0.0, 0.0, 3.0)])}


def instance_ports(n: int) -> tuple[int, int, int]:
    """``mars-sitl --instance N``: (simulator TCP port, default telemetry UDP port, sysid)."""
    from sitl.hil import BASE_PORT
    from sitl.launch import GCS_BASE_PORT, GCS_PORT_STRIDE

    return BASE_PORT + n, GCS_BASE_PORT + GCS_PORT_STRIDE * n, 1 + n


def mission_points(kind: str, k: int) -> tuple[float, list[tuple[float, float, float]]]:
    takeoff, pts = MISSIONS[kind]
    return takeoff, [(n, e + float(k), h) for n, e, h in pts]


def write_offsets(path: Path, takeoff: float, pts) -> None:
    lines = ["MARS-GCS OFFSETS 1", f"takeoff {takeoff:g}"]
    lines += [f"waypoint {n:g} {e:g} {h:g} 1" for n, e, h in pts]
    lines.append("land")
    path.write_text("\n".join(lines) + "\n")


# ====================================================================== the pymavlink client (a subprocess)
def client_main(argv) -> int:
    """``python bench/load.py client --port P --mission FILE.json --out RES.json [--max-rate] [--timeout S]``"""
    ap = argparse.ArgumentParser(prog="bench/load.py client")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--mission", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--max-rate", action="store_true")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args(argv)
    res = {"ok": False, "error": None}
    try:
        PyClient(args.port, json.loads(Path(args.mission).read_text()), args.max_rate, args.timeout, res).run()
    except Exception as exc:          # reported in the result, judged by the parent
        res["error"] = f"{type(exc).__name__}: {exc}"
    Path(args.out).write_text(json.dumps(res))
    return 0


class PyClient:
    def __init__(self, port: int, mission: dict, max_rate: bool, timeout: float, res: dict):
        os.environ["MAVLINK20"] = "1"
        from pymavlink import mavutil

        self.mav = mavutil.mavlink
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
        try:       # room for ~4 s of the max-rate stream while this ordinary process waits for a core
            self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        except OSError:
            pass
        self.mission, self.max_rate, self.timeout, self.res = mission, max_rate, timeout, res
        self.sysids: set[int] = set()
        self.target = 0
        self.last: dict = {}
        self.stamps: dict[str, list] = {"ATTITUDE": [], "LOCAL_POSITION_NED": []}
        self.reached: list = []
        self.texts: list[str] = []
        self.counts: dict[str, int] = {}
        self._next_hb = 0.0
        self.end = time.monotonic() + timeout

    # ---- receive
    def recv(self, types=None, timeout: float = 1.0, cond=None):
        end = min(self.end, time.monotonic() + timeout)
        while True:
            now = time.monotonic()
            if now >= self._next_hb:
                self.conn.mav.heartbeat_send(self.mav.MAV_TYPE_GCS, self.mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                             self.mav.MAV_STATE_ACTIVE)
                self._next_hb = now + 1.0
            if now >= end:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(end - now, 0.05))
            if m is None:
                continue
            t = m.get_type()
            if t == "BAD_DATA":
                continue
            self.sysids.add(m.get_srcSystem())
            self.counts[t] = self.counts.get(t, 0) + 1
            self.last[t] = m
            if t in self.stamps:
                self.stamps[t].append((m.time_boot_ms, time.time()))
            elif t == "STATUSTEXT":
                self.texts.append(m.text)
            elif t == "MISSION_ITEM_REACHED":
                lp = self.last.get("LOCAL_POSITION_NED")
                self.reached.append((m.seq, (lp.x, lp.y) if lp is not None else (math.nan, math.nan)))
            if (types is None or t in types) and (cond is None or cond(m)):
                return m

    def command(self, cmd: int, *p: float, tries: int = 5, accept_only: bool = False):
        p = list(p) + [0.0] * (7 - len(p))
        for conf in range(tries):
            self.conn.mav.command_long_send(self.target, 1, cmd, conf, *p)
            a = self.recv(("COMMAND_ACK",), 2.0, cond=lambda m: m.command == cmd
                          and m.result != self.mav.MAV_RESULT_IN_PROGRESS)
            if a is not None and (not accept_only or a.result == 0):
                return a
        return None

    # ---- the flight
    def run(self) -> None:
        mav, res = self.mav, self.res
        hb = self.recv(("HEARTBEAT",), 120.0, cond=lambda m: m.get_srcComponent() == 1 and m.type != mav.MAV_TYPE_GCS)
        if hb is None:
            raise RuntimeError("no vehicle heartbeat")
        self.target = hb.get_srcSystem()
        if self.max_rate:
            from autopilot.gcs import telemetry as tm

            for name in tm.BUILDERS:
                if name not in tm.ON_REQUEST_ONLY:
                    self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mav, "MAVLINK_MSG_ID_" + name), 1)
            self.conn.mav.request_data_stream_send(self.target, 1, mav.MAV_DATA_STREAM_ALL, 65535, 1)
            res["interval_us"] = {}
            for name in ("ATTITUDE", "LOCAL_POSITION_NED"):
                mid = getattr(mav, "MAVLINK_MSG_ID_" + name)
                for _ in range(5):
                    self.conn.mav.command_long_send(self.target, 1, mav.MAV_CMD_GET_MESSAGE_INTERVAL, 0, mid, 0, 0,
                                                    0, 0, 0, 0)
                    mi = self.recv(("MESSAGE_INTERVAL",), 2.0, cond=lambda m, i=mid: m.message_id == i)
                    if mi is not None:
                        res["interval_us"][name] = mi.interval_us
                        break
        home = None
        for _ in range(10):
            self.conn.mav.command_long_send(self.target, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            h = self.recv(("HOME_POSITION",), 1.0)
            if h is not None:
                home = (h.latitude * 1e-7, h.longitude * 1e-7, h.altitude * 1e-3)
                break
        if home is None:
            raise RuntimeError("no HOME_POSITION")
        from gcs_tools import geo

        takeoff, pts = self.mission["takeoff"], self.mission["points"]
        F = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        rows = [(F, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, takeoff)]
        targets = {}
        for n, e, h in pts:
            lat, lon = geo.offset_to_latlon(home, n, e)
            x, y = int(round(lat * 1e7)), int(round(lon * 1e7))
            targets[len(rows)] = geo.latlon_to_offset(home, x * 1e-7, y * 1e-7)
            rows.append((F, mav.MAV_CMD_NAV_WAYPOINT, x, y, h))
        rows.append((F, mav.MAV_CMD_NAV_LAND, 0, 0, 0.0))
        self.upload(rows)
        end = time.monotonic() + 120.0
        while self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, accept_only=True) is None:
            if time.monotonic() > end:
                raise RuntimeError(f"arming refused: {self.texts[-3:]}")
            self.recv(None, 1.0)
        t_arm = self.last["ATTITUDE"].time_boot_ms * 1e-3 if "ATTITUDE" in self.last else 0.0
        if self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, AUTO,
                        accept_only=True) is None:
            raise RuntimeError(f"AUTO refused: {self.texts[-3:]}")
        airborne = False
        while True:
            if self.recv(("HEARTBEAT", "EXTENDED_SYS_STATE"), 1.0) is None and time.monotonic() >= self.end:
                raise RuntimeError("timed out before the landing")
            hb, es = self.last.get("HEARTBEAT"), self.last.get("EXTENDED_SYS_STATE")
            armed = bool(hb and hb.get_srcComponent() == 1 and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)
            ls = es.landed_state if es else 0
            if armed and ls not in (0, mav.MAV_LANDED_STATE_ON_GROUND):
                airborne = True
            if airborne and not armed and ls == mav.MAV_LANDED_STATE_ON_GROUND:
                break
        self.recv(("__none__",), 0.3)
        t_end = self.last["ATTITUDE"].time_boot_ms * 1e-3
        errs = {}
        for seq, ne in self.reached:
            if seq in targets and seq not in errs:
                errs[seq] = math.hypot(ne[0] - targets[seq][0], ne[1] - targets[seq][1])
        res.update(ok=set(errs) == set(targets) and all(v < TOL_M for v in errs.values()),
                   reached=[[s, round(errs[s], 3)] for s in sorted(errs)], planned=sorted(targets),
                   targets={str(s): list(v) for s, v in targets.items()}, window_s=[t_arm, t_end],
                   sysids_seen=sorted(self.sysids), gcs_link_lost=sum("GCS link lost" in t for t in self.texts),
                   statustext=self.texts[-10:], counts=self.counts, stamps=self.stamps, sysid=self.target,
                   packets_lost=int(self.conn.mav_loss))

    def upload(self, rows) -> None:
        mav = self.mav
        n = len(rows)
        self.conn.mav.mission_count_send(self.target, 1, n, 0)
        misses = 0
        while True:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), 2.0)
            if m is None:
                misses += 1
                if misses > 5:
                    raise RuntimeError("mission upload: the vehicle stopped asking")
                self.conn.mav.mission_count_send(self.target, 1, n, 0)
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type != mav.MAV_MISSION_ACCEPTED:
                    raise RuntimeError(f"mission refused ({m.type}): {self.texts[-2:]}")
                return
            f, c, x, y, z = rows[m.seq]
            hold = 1.0 if c == mav.MAV_CMD_NAV_WAYPOINT else 0.0
            self.conn.mav.mission_item_int_send(self.target, 1, m.seq, f, c, 1 if m.seq == 0 else 0, 1, hold, 0, 0,
                                                math.nan, x, y, z, 0)


# ====================================================================== the orchestra
def _popen(args, log: Path, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1", MAVLINK20="1")
    f = open(log, "wb")          # noqa: SIM115 - closed with the process (the child holds its own copy)
    try:
        return subprocess.Popen(args, cwd=REPO, env=env, stdin=subprocess.DEVNULL, stdout=f, stderr=f,
                                start_new_session=True, **kw)
    finally:
        f.close()


def _stop(procs, steps=((signal.SIGINT, 30.0), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0))) -> None:
    """Stop children we started, by their pids, all at once (each signal to every live one, then a bounded wait),
    then anything left of the process groups (sessions) they lead."""
    procs = [p for p in procs if p is not None]
    for sig, wait in steps:
        live = [p for p in procs if p.poll() is None]
        if not live:
            break
        for p in live:
            try:
                p.send_signal(sig)
            except OSError:
                pass
        end = time.monotonic() + wait
        for p in live:
            try:
                p.wait(max(0.05, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
    for p in procs:
        try:
            os.killpg(p.pid, 0)
        except OSError:
            continue                  # the group is empty
        time.sleep(1.0)
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except OSError:
            pass


def _ordinary() -> None:
    """A busy loop is an ordinary process (SCHED_OTHER, nice 0) even when the bench runs under ``chrt``/``nice``:
    the load it stands for is someone else's work."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, 0, 0)
    except (OSError, AttributeError):
        pass


def _pct(xs, q: float):
    if not xs:
        return None
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, int(math.ceil(q * len(xs))) - 1))]


def _window_missed(rec: dict, window) -> tuple[int, float]:
    """Missed periods and the worst lateness among the overruns that began inside ``window`` (sim s)."""
    if not window:
        return 0, 0.0
    t0, t1 = window
    rows = [r for r in rec.get("overrun_log", []) if t0 <= r[0] <= t1]
    return sum(r[1] for r in rows), max((r[2] for r in rows), default=0.0)


def _tlog_view(path: Path) -> dict:
    """What a mars-gcs client heard (its --log tlog): sysids, STATUSTEXTs."""
    from pymavlink import mavutil

    sysids, texts = set(), []
    if not path.exists():
        return {"sysids_seen": [], "statustext": []}
    log = mavutil.mavlink_connection(str(path), robust_parsing=True)
    try:
        while True:
            m = log.recv_match()
            if m is None:
                break
            if m.get_type() == "BAD_DATA" or m.get_srcSystem() == 255:
                continue           # our own (the tlog keeps both directions)
            sysids.add(m.get_srcSystem())
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
    finally:
        log.close()
    return {"sysids_seen": sorted(sysids), "statustext": texts}


def run_load(instances: list[int], speedup: float = 1.0, clients=None, busy: int = 0, workdir: Path | None = None,
             mission: str = "square", timeout_s: float = 600.0, feedback: str = "ekf", rt_priority: int = 0) -> dict:
    """Fly one vehicle per instance at once, each by its client; -> the figures (``figures_text``).
    ``rt_priority`` > 0: ``mars-sitl --rt-priority RT_PRIORITY`` (its two processes under SCHED_FIFO once warmed up)."""
    clients = list(clients or ["pymavlink-max", "mars-gcs", "pymavlink", "mars-gcs"])
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="bench-load-")
        workdir = Path(tmp.name)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    out = {"vehicles": [], "speedup": speedup, "cpus": os.cpu_count(), "mission": mission, "rt_priority": rt_priority,
           "load_before": os.getloadavg()[0]}
    busy_procs, sitls, procs = [], [], []
    try:
        for _ in range(busy):
            busy_procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True,
                                               stdin=subprocess.DEVNULL, preexec_fn=_ordinary))
        vs = []
        for k, inst in enumerate(instances):
            tcp, udp, sysid = instance_ports(inst)
            kind = clients[k % len(clients)]
            if kind not in CLIENTS:
                raise ValueError(f"unknown client {kind!r}: choose from {', '.join(CLIENTS)}")
            d = workdir / f"v{k}"
            d.mkdir(exist_ok=True)
            v = {"instance": inst, "tcp": tcp, "port": udp, "sysid": sysid, "client": kind,
                 "max_rate": kind == "pymavlink-max", "dir": d}
            v["sitl"] = _popen([sys.executable, "-m", "sitl.launch", "--speedup", repr(float(speedup)), "--instance",
                                str(inst), "--out", f"udp:127.0.0.1:{udp}", "--feedback", feedback, "--log",
                                str(d / "log"), *(["--rt-priority", str(rt_priority)] if rt_priority else [])],
                               d / "mars-sitl.err")
            sitls.append(v["sitl"])
            vs.append(v)
        t_ready = time.monotonic()
        for v in vs:                         # every vehicle up before any client starts (their start-ups overlap)
            err = v["dir"] / "mars-sitl.err"
            while f"autopilot: instance {v['instance']}" not in err.read_text(errors="replace"):
                if v["sitl"].poll() is not None or time.monotonic() - t_ready > 600:
                    raise RuntimeError(f"vehicle {v['instance']} did not start: "
                                       f"{err.read_text(errors='replace')[-400:]}")
                time.sleep(0.1)
        out["ready_s"] = time.monotonic() - t_ready
        for k, v in enumerate(vs):
            takeoff, pts = mission_points(mission, k)
            d = v["dir"]
            if v["client"] == "mars-gcs":
                write_offsets(d / "mission.offsets", takeoff, pts)
                v["planned_points"] = pts
                v["proc"] = _popen([sys.executable, "-m", "gcs_tools.cli", "fly", str(d / "mission.offsets"),
                                    "--connect", f"udpin:127.0.0.1:{v['port']}", "--json", "--wait", "120",
                                    "--timeout", f"{timeout_s:g}", "--log", str(d / "gcs.tlog")], d / "client.out")
            else:
                (d / "mission.json").write_text(json.dumps({"takeoff": takeoff, "points": pts}))
                args = [sys.executable, str(Path(__file__).resolve()), "client", "--port", str(v["port"]),
                        "--mission", str(d / "mission.json"), "--out", str(d / "client.json"),
                        "--timeout", f"{timeout_s:g}"]
                if v["max_rate"]:
                    args.append("--max-rate")
                v["proc"] = _popen(args, d / "client.out")
            procs.append(v["proc"])
        t_fly = time.monotonic()
        for v in vs:
            try:
                v["proc"].wait(max(1.0, timeout_s + 60.0 - (time.monotonic() - t_fly)))
            except subprocess.TimeoutExpired:
                _stop([v["proc"]])
        out["fly_wall_s"] = time.monotonic() - t_fly
        out["load_during"] = os.getloadavg()[0]
    finally:
        _stop(procs)
        _stop(sitls)
        left = 0
        for p in busy_procs:
            p.kill()
            p.wait(5)
            left += p.poll() is None
        out["busy"] = {"started": len(busy_procs), "left_running": left}
    out["load_after"] = os.getloadavg()[0]
    for v in vs:
        out["vehicles"].append(_judge(v, speedup))
    if tmp is not None:
        tmp.cleanup()
    return out


def _judge(v: dict, speedup: float) -> dict:
    d = v["dir"]
    r = {k: v[k] for k in ("instance", "tcp", "port", "sysid", "client", "max_rate")}
    err = (d / "mars-sitl.err").read_text(errors="replace")
    r["hil_link_lost"] = "link lost" in err or "silent for" in err
    try:
        rec = json.loads((d / "log" / "sitl.json").read_text())
    except (OSError, ValueError):
        rec = {}
    r["record"] = {k: rec.get(k) for k in ("paced", "periods", "missed_periods", "overruns", "max_late_ms",
                                           "max_late_at_s", "late_ms_hist", "slips", "slipped_s", "ticks",
                                           "sim_time_s", "rtf", "cpu_s")}
    r["tail"] = err.strip().splitlines()[-3:]
    ap_line = [ln for ln in err.splitlines() if ln.startswith("autopilot: ") and "); link {" in ln]
    try:         # the autopilot's own step on the wall clock (hil_link: tick arrival to answer)
        ap = json.loads(ap_line[-1].split("); link ", 1)[1]) if ap_line else {}
    except ValueError:
        ap = {}
    # None when the autopilot printed no summary: seen under --rt-priority, it died of a KeyboardInterrupt raised
    # outside its handlers ("autopilot: interrupted") when the launcher's SIGTERM met the end of the run
    r["autopilot"] = {k: ap.get(k) for k in ("ticks", "cpu_s", "step_max_ms", "steps_over_period")}
    sim = rec.get("sim_time_s") or 0.0
    # CPU of the vehicle's two processes per simulated second (the cost of real time, whatever the load)
    r["cpu_per_sim_s"] = ((rec.get("cpu_s") or 0.0) + (ap.get("cpu_s") or 0.0)) / sim if sim > 0 else None
    if v["client"] == "mars-gcs":
        text = (d / "client.out").read_text(errors="replace").strip()
        try:
            fly = json.loads(text.splitlines()[-1])
        except (ValueError, IndexError):
            fly = {"ok": False}
            r["error"] = text[-300:]
        seen = _tlog_view(d / "gcs.tlog")
        rows = fly.get("reached", [])
        r["reached"] = [x["seq"] for x in rows if x.get("reached")]
        r["planned"] = [x["seq"] for x in rows]
        r["waypoint_error_m"] = [x.get("error_m") for x in rows]
        r["sysids_seen"] = seen["sysids_seen"]
        r["gcs_link_lost"] = sum("GCS link lost" in t for t in seen["statustext"])
        ok = bool(fly.get("ok"))
        if "flight_time_s" in fly and "sim_time_s" in fly:
            window = [fly["sim_time_s"] - fly["flight_time_s"] - 0.5, fly["sim_time_s"]]
        else:
            window = None
    else:
        try:
            c = json.loads((d / "client.json").read_text())
        except (OSError, ValueError):
            c = {"ok": False, "error": (d / "client.out").read_text(errors="replace")[-300:]}
        r["error"] = c.get("error")
        r["reached"] = [s for s, _ in c.get("reached", [])]
        r["planned"] = c.get("planned", [])
        r["waypoint_error_m"] = [e for _, e in c.get("reached", [])]
        r["sysids_seen"] = c.get("sysids_seen", [])
        r["gcs_link_lost"] = c.get("gcs_link_lost", 0)
        r["interval_us"] = c.get("interval_us")
        ok = bool(c.get("ok"))
        window = c.get("window_s")
        lat = []
        w0 = rec.get("wall0_unix_s")
        stamps = c.get("stamps", {})
        if w0 and speedup > 0:
            slips = rec.get("slip_log") or []
            slip_t = [row[0] for row in slips]
            for name in ("ATTITUDE", "LOCAL_POSITION_NED"):
                for tb, rx in stamps.get(name, []):
                    j = bisect.bisect_right(slip_t, tb * 1e-3 + 1e-9)     # slips at or before this tick
                    due = w0 + tb * 1e-3 / speedup + (slips[j - 1][1] if j else 0.0)
                    lat.append((rx - due) * 1e3)
        r["latency_ms"] = {"n": len(lat), "p50": _pct(lat, 0.5), "p95": _pct(lat, 0.95),
                           "max": max(lat) if lat else None}
        att = sorted({tb for tb, _ in stamps.get("ATTITUDE", [])})
        if v["max_rate"] and len(att) > 10:
            # the rate in simulation time over the flight (after the requests took effect): median stamp spacing
            gaps = [b - a for a, b in zip(att[len(att) // 4:], att[len(att) // 4 + 1:], strict=False)]
            r["attitude_sim_hz"] = 1000.0 / statistics.median(gaps)
        r["messages_received"] = sum((c.get("counts") or {}).values())
        r["packets_lost"] = c.get("packets_lost")     # MAVLink sequence gaps the client saw (UDP drops at the client)
    r["window_s"] = window
    wm, wl = _window_missed(rec, window)
    r["mission_missed_periods"], r["mission_max_late_ms"] = wm, wl
    r["ok"] = ok and r["sysids_seen"] == [r["sysid"]] and r["gcs_link_lost"] == 0 and not r["hil_link_lost"]
    return r


def figures_text(res: dict) -> str:
    lines = [f"load_machine cpus {res['cpus']} loadavg_1min before {res['load_before']:.2f} during "
             f"{res.get('load_during', float('nan')):.2f} after {res['load_after']:.2f} busy {res['busy']['started']} "
             f"vehicles_rt_priority {res.get('rt_priority', 0) or 'none (SCHED_OTHER)'}"]
    tot_missed = tot_periods = 0
    worst = 0.0
    lats = []
    for v in res["vehicles"]:
        rec = v["record"]
        missed, periods = rec.get("missed_periods") or 0, rec.get("periods") or 0
        tot_missed += missed
        tot_periods += periods
        worst = max(worst, rec.get("max_late_ms") or 0.0)
        lat = v.get("latency_ms") or {}
        if lat.get("n"):
            lats.append(lat)
        lat_s = (f" latency_ms p50 {lat['p50']:.1f} p95 {lat['p95']:.1f} max {lat['max']:.1f} (n {lat['n']})"
                 if lat.get("n") else "")
        rate = f" attitude_sim_hz {v['attitude_sim_hz']:.1f}" if "attitude_sim_hz" in v else ""
        if v.get("packets_lost") is not None:
            rate += f" client_packets_lost {v['packets_lost']}"
        lines.append(f"load_vehicle instance {v['instance']} sysid {v['sysid']} client {v['client']} ok {v['ok']} "
                     f"waypoints {len(v['reached'])}/{len(v['planned'])} sysids_seen {v['sysids_seen']} "
                     f"missed_periods {missed}/{periods} max_late_ms {rec.get('max_late_ms') or 0.0:.1f} "
                     f"slips {rec.get('slips') or 0} ({rec.get('slipped_s') or 0.0:.2f} s) "
                     f"mission_missed {v['mission_missed_periods']} mission_max_late_ms "
                     f"{v['mission_max_late_ms']:.1f} gcs_link_lost {v['gcs_link_lost']} "
                     f"hil_link_lost {v['hil_link_lost']} rtf {rec.get('rtf') or 0:.2f} cpu_per_sim_s "
                     f"{v.get('cpu_per_sim_s') or 0.0:.3f} autopilot_steps_over_period "
                     f"{v['autopilot'].get('steps_over_period')} step_max_ms "
                     f"{v['autopilot'].get('step_max_ms') or 0.0:.1f}{rate}{lat_s}")
    lines.append(f"load_vehicles {len(res['vehicles'])} speedup {res['speedup']:g} ok "
                 f"{sum(v['ok'] for v in res['vehicles'])}/{len(res['vehicles'])} ready_s {res.get('ready_s', 0):.1f} "
                 f"fly_wall_s {res.get('fly_wall_s', 0):.1f}")
    lines.append(f"load_missed_periods {tot_missed} of {tot_periods} "
                 f"({100.0 * tot_missed / tot_periods if tot_periods else 0:.2f} %) max_late_ms {worst:.1f}")
    if lats:
        lines.append("load_latency_ms " + " ; ".join(f"p50 {x['p50']:.1f} p95 {x['p95']:.1f}" for x in lats))
    cps = [v["cpu_per_sim_s"] for v in res["vehicles"] if v.get("cpu_per_sim_s")]
    if cps:
        lines.append(f"load_cpu_cores_needed_at_speedup_1 {sum(cps):.2f} (sum over the vehicles of their two processes' "
                     f"CPU s per simulated s; the machine has {res['cpus']})")
    lines.append(f"load_link_losses gcs {sum(v['gcs_link_lost'] for v in res['vehicles'])} "
                 f"hil {sum(bool(v['hil_link_lost']) for v in res['vehicles'])}")
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["client"]:
        return client_main(argv[1:])
    ap = argparse.ArgumentParser(prog="python bench/load.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--busy", type=int, default=0, help="busy-loop children (one per core: --busy 2)")
    ap.add_argument("--instance", type=int, default=0, help="first instance N (vehicles N..N+V-1; default 0)")
    ap.add_argument("--mission", default="square", choices=sorted(MISSIONS))
    ap.add_argument("--clients", default="pymavlink-max,mars-gcs,pymavlink,mars-gcs")
    ap.add_argument("--feedback", default="ekf", choices=("ekf", "truth"))
    ap.add_argument("--timeout", type=float, default=600.0, help="wall s per mission")
    ap.add_argument("--rt-priority", type=int, default=0, help="mars-sitl --rt-priority N for every vehicle "
                    "(SCHED_FIFO once warmed up; needs CAP_SYS_NICE); 0: ordinary scheduling")
    ap.add_argument("--keep", default=None, metavar="DIR", help="keep every vehicle's logs and records in DIR")
    ap.add_argument("--json", action="store_true", help="the figures as one JSON line at the end")
    args = ap.parse_args(argv)
    clients = args.clients.split(",")
    if not 1 <= args.vehicles <= 16 or not 0 <= args.instance <= 254 - args.vehicles or args.speedup < 0 \
            or args.busy < 0 or any(c not in CLIENTS for c in clients) or not 0 <= args.rt_priority <= 99 \
            or (args.rt_priority and args.speedup == 0):
        print("error: bench/load.py: --vehicles 1..16, --instance 0..(254 - vehicles), --speedup >= 0, --busy >= 0, "
              f"--clients from {', '.join(CLIENTS)}, --rt-priority 0..99 (not with --speedup 0)", file=sys.stderr)
        return 2
    from sitl.launch import port_free

    insts = list(range(args.instance, args.instance + args.vehicles))
    busy = [n for n in insts if not port_free(instance_ports(n)[0])]
    if busy:
        print(f"error: bench/load.py: instances {busy} are in use (their simulator port is taken): --instance",
              file=sys.stderr)
        return 2
    if args.rt_priority:
        try:               # can we?  (tried on this process and undone; mars-sitl checks again)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError as exc:
            print(f"error: bench/load.py: --rt-priority needs CAP_SYS_NICE ({exc.strerror})", file=sys.stderr)
            return 2
    res = run_load(insts, args.speedup, clients, args.busy, Path(args.keep) if args.keep else None, args.mission,
                   args.timeout, args.feedback, args.rt_priority)
    print(figures_text(res), flush=True)
    if args.json:
        print(json.dumps(res, default=str))
    return 0 if all(v["ok"] for v in res["vehicles"]) else 1


if __name__ == "__main__":
    sys.exit(main())
