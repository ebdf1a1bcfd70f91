"""End-to-end test helpers: ``mars-sitl`` as a subprocess that is always stopped, a small pymavlink ground
station (the tests' own, not ``gcs_tools``), and the flight record's ground truth.

Instances and ports: each e2e run leases a free instance N (``proc_helpers.lease_instance``: simulator
tcp:4560+N, sysid 1+N, the GCS port ``14550 + 10 N`` -- mars-sitl's own default -- and the next two ports, all
checked free, and no other test run on the machine holds it), so no two tests, nor two concurrent test runs,
share a port; processes are stopped by the pids the test started and the process group it created.

Clocks: the vehicle's ``time_boot_ms`` and the flight record's ODOMETRY ``time_usec`` are both simulation
time from the start of the run; the link-loss judgement is the endpoint's and runs on wall time, so the
helpers that pace heartbeats use ``time.monotonic`` (these are network clients, not simulation code).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

os.environ["MAVLINK20"] = "1"          # before pymavlink is imported: MAVLink 2 extension fields on send
from proc_helpers import gcs_port, lease_instance, reap_group, stop_process  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools import geo  # noqa: E402
from sitl.launch import release_instance  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
mav = mavutil.mavlink
ENV = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1", MAVLINK20="1")
LANDED_ON_GROUND = mav.MAV_LANDED_STATE_ON_GROUND
# the default mission's shape (missions/default.plan) at half its size, to keep each e2e flight short
# (~45 s simulated): north, east (m from home), height above home (m)
SQUARE = [(5.0, 0.0, 3.0), (5.0, 5.0, 4.0), (0.0, 5.0, 4.0), (0.0, 0.0, 3.0)]
TAKEOFF_M = 3.0
TOL_M = 0.5                                # issue 8: waypoints and landing within 0.5 m horizontally


# ====================================================================== the simulator process
class Sitl:
    """``python -m sitl.launch --speedup S --instance N --out udp:127.0.0.1:PORT [--log DIR] ...`` in a session
    of its own, on an instance leased to this test (``proc_helpers.lease_instance``: its simulator port and
    ``port``..``port + 2`` free, no other test run holds it).  Use as a context manager: the exit stops the
    launcher by its pid (SIGINT, then SIGTERM, then SIGKILL, each bounded), then anything left of the process
    group it leads, and fails if anything was left."""

    def __init__(self, workdir: Path, speedup: float = 0.0, log: bool = True,
                 feedback: str = "truth", extra: Iterable[str] = ()):
        self.instance: int | None = None
        self.port = self.sysid = 0
        self.speedup = speedup
        self.feedback = feedback
        self.extra = list(extra)
        self.workdir = Path(workdir)
        self.log_dir = self.workdir / "sitl-log" if log else None
        self.err_path: Path | None = None
        self.proc: subprocess.Popen | None = None
        self.orphans: list[int] = []

    # ---- lifecycle
    def start(self, ready_timeout: float = 120.0) -> Sitl:
        self.instance = inst = lease_instance()
        self.port, self.sysid = gcs_port(inst), 1 + inst
        self.err_path = self.workdir / f"mars-sitl-{inst}.err"
        self.args = ["--speedup", repr(float(self.speedup)), "--instance", str(inst), "--out",
                     f"udp:127.0.0.1:{self.port}", "--feedback", self.feedback, *self.extra]
        if self.log_dir is not None:
            self.args += ["--log", str(self.log_dir)]
        self.workdir.mkdir(parents=True, exist_ok=True)
        self._err = open(self.err_path, "wb")
        self.proc = subprocess.Popen([sys.executable, "-m", "sitl.launch", *self.args], cwd=REPO, env=ENV,
                                     stdin=subprocess.DEVNULL, stdout=self._err, stderr=self._err,
                                     start_new_session=True)
        end = time.monotonic() + ready_timeout
        ready = f"autopilot: instance {inst}"
        while ready not in self.stderr():
            if self.proc.poll() is not None:
                raise RuntimeError(f"mars-sitl exited with {self.proc.returncode}: {self.tail()}")
            if time.monotonic() > end:
                raise RuntimeError(f"mars-sitl not ready within {ready_timeout:g} s: {self.tail()}")
            time.sleep(0.1)
        return self

    def stderr(self) -> str:
        try:
            return self.err_path.read_text(errors="replace") if self.err_path else ""
        except OSError:
            return ""

    def tail(self, n: int = 6) -> str:
        return " | ".join(self.stderr().strip().splitlines()[-n:])

    def stop(self, grace_s: float = 20.0) -> list[int]:
        """Stop the launcher (it stops its children) and release the instance; returns the pids of its
        process group that were still alive afterwards (orphans, killed)."""
        p = self.proc
        if p is None:
            if self.instance is not None:
                release_instance(self.instance)
            return []
        try:
            stop_process(p, ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)))
            # the launcher stops its children before exiting; anything left of its group is an orphan
            self.orphans = reap_group(p.pid)
        finally:
            self._err.close()
            self.proc = None
            release_instance(self.instance)
        return self.orphans

    def __enter__(self) -> Sitl:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(self, exc_type, exc, tb) -> None:
        orphans = self.stop()
        if exc_type is None:
            assert not orphans, f"processes of instance {self.instance} left running: {orphans}"

    @property
    def tlog(self) -> Path:
        assert self.log_dir is not None
        return self.log_dir / "flight.tlog"


# ====================================================================== ground truth from the flight record
@dataclass
class Truth:
    """ODOMETRY truth of the sitl's flight record (50 Hz): t (s, simulation), ned (m from home, NED)."""
    t: np.ndarray
    ned: np.ndarray

    @classmethod
    def load(cls, tlog: Path) -> Truth:
        log = mavutil.mavlink_connection(str(tlog), notimestamps=False, robust_parsing=True)
        rows = []
        try:
            while True:
                m = log.recv_match(type="ODOMETRY")
                if m is None:
                    break
                rows.append((m.time_usec * 1e-6, m.x, m.y, m.z))
        finally:
            log.close()
        assert rows, f"{tlog}: no ODOMETRY truth"
        a = np.array(rows)
        return cls(a[:, 0], a[:, 1:])

    def at(self, t_s: float) -> np.ndarray:
        return np.array([np.interp(t_s, self.t, self.ned[:, k]) for k in range(3)])

    def final(self) -> np.ndarray:
        return self.ned[-1]

    def max_height(self) -> float:
        return float(-self.ned[:, 2].min())


def horiz(a, b) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


# ====================================================================== a small pymavlink ground station
@dataclass
class Seen:
    statustext: list[tuple[float, float, str]] = field(default_factory=list)   # (wall s, sim s, text)
    reached: list[tuple[int, float, tuple[float, float, float]]] = field(default_factory=list)  # seq, sim s, ned
    acks: list = field(default_factory=list)
    modes: list[int] = field(default_factory=list)


class Gcs:
    """pymavlink on ``udpin:127.0.0.1:PORT`` (where the vehicle sends): GCS heartbeats at 1 Hz wall time while
    ``heartbeats`` is True (sent from the receive loop), the latest message of each type in ``last``."""

    def __init__(self, port: int, sysid: int = 255, compid: int = 190):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid, autoreconnect=False)
        self.target = 0
        self.last: dict = {}
        self.seen = Seen()
        self.t_sim = 0.0                       # latest time_boot_ms seen (s of simulation)
        self.heartbeats = True
        self.hb_sent: list[float] = []         # wall times of our heartbeats
        self.hb_sim: list[float] = []          # the vehicle's simulation time when each was sent
        self._next_hb = 0.0

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Gcs:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- receive
    def _beat(self) -> None:
        now = time.monotonic()
        if self.heartbeats and now >= self._next_hb:
            self.conn.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
            self.hb_sent.append(now)
            self.hb_sim.append(self.t_sim)
            self._next_hb = now + 1.0

    def _note(self, m) -> None:
        t = m.get_type()
        self.last[t] = m
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.t_sim = tb * 1e-3
        if t == "STATUSTEXT":
            self.seen.statustext.append((time.monotonic(), self.t_sim, m.text))
        elif t == "MISSION_ITEM_REACHED":
            lp = self.last.get("LOCAL_POSITION_NED")
            self.seen.reached.append((m.seq, self.t_sim, (lp.x, lp.y, lp.z) if lp else (math.nan,) * 3))
        elif t == "COMMAND_ACK":
            self.seen.acks.append(m)
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
            if not self.seen.modes or self.seen.modes[-1] != m.custom_mode:
                self.seen.modes.append(m.custom_mode)

    def recv(self, types=None, timeout: float = 1.0, cond: Callable | None = None):
        end = time.monotonic() + timeout
        while True:
            self._beat()
            left = end - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.1))
            if m is None or m.get_type() == "BAD_DATA":
                continue
            if self.target and m.get_srcSystem() != self.target:
                continue
            self._note(m)
            if (types is None or m.get_type() in types) and (cond is None or cond(m)):
                return m

    def pump(self, duration: float) -> None:
        self.recv(("__none__",), duration)

    def wait(self, pred: Callable[[], bool], timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while not pred():
            assert time.monotonic() < end, f"timed out after {timeout:g} s waiting for {what}"
            self.recv(None, 0.2)

    def connect(self, timeout: float = 30.0) -> int:
        m = self.recv(("HEARTBEAT",), timeout, cond=lambda m: m.get_srcComponent() == 1
                      and m.type != mav.MAV_TYPE_GCS)
        assert m is not None, "no vehicle heartbeat"
        self.target = m.get_srcSystem()
        self._note(m)
        return self.target

    # ---- state
    @property
    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> int:
        hb = self.last.get("HEARTBEAT")
        return hb.custom_mode if hb else -1

    @property
    def landed_state(self) -> int:
        m = self.last.get("EXTENDED_SYS_STATE")
        return m.landed_state if m else 0

    @property
    def ned(self) -> tuple[float, float, float]:
        lp = self.last.get("LOCAL_POSITION_NED")
        return (lp.x, lp.y, lp.z) if lp else (math.nan,) * 3

    def texts(self) -> list[str]:
        return [t for _, _, t in self.seen.statustext]

    # ---- commands
    def command(self, cmd: int, *params: float, target_system: int | None = None, timeout: float = 3.0,
                tries: int = 3):
        """COMMAND_LONG; the final COMMAND_ACK for it, or None if there was none."""
        p = list(params) + [0.0] * (7 - len(params))
        ts = self.target if target_system is None else target_system
        for conf in range(tries):
            self.conn.mav.command_long_send(ts, 1, cmd, conf, *p)
            m = self.recv(("COMMAND_ACK",), timeout, cond=lambda m: m.command == cmd
                          and m.result != mav.MAV_RESULT_IN_PROGRESS)
            if m is not None:
                return m
        return None

    def set_mode(self, custom_mode: int):
        return self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def arm(self, arm: bool = True):
        return self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def param_set(self, name: str, value: float, timeout: float = 3.0) -> float:
        for _ in range(3):
            self.conn.mav.param_set_send(self.target, 1, name.encode(), float(value), mav.MAV_PARAM_TYPE_REAL32)
            m = self.recv(("PARAM_VALUE",), timeout, cond=lambda m: m.param_id == name)
            if m is not None:
                return m.param_value
        raise AssertionError(f"no PARAM_VALUE echo for {name}")

    def home(self, timeout: float = 10.0) -> tuple[float, float, float]:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.conn.mav.command_long_send(self.target, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0,
                                            mav.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
            m = self.recv(("HOME_POSITION",), 1.0)
            if m is not None:
                return m.latitude * 1e-7, m.longitude * 1e-7, m.altitude * 1e-3
        raise AssertionError("no HOME_POSITION")

    # ---- mission protocol (the GCS side, MISSION_ITEM_INT)
    def upload(self, items: list[tuple], mission_type: int = 0, timeout: float = 2.0) -> int:
        """items: (frame, command, p1, p2, p3, p4, x, y, z) with x, y already scaled to int.
        -> the MISSION_ACK result; the vehicle asks with MISSION_REQUEST_INT."""
        n = len(items)
        self.conn.mav.mission_count_send(self.target, 1, n, mission_type)
        retries = 0
        while True:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), timeout)
            if m is None:
                retries += 1
                assert retries <= 5, "mission upload: the vehicle stopped asking"
                self.conn.mav.mission_count_send(self.target, 1, n, mission_type)
                continue
            if m.get_type() == "MISSION_ACK":
                return m.type
            assert m.get_type() == "MISSION_REQUEST_INT", "the vehicle must ask for MISSION_ITEM_INT"
            assert 0 <= m.seq < n, f"asked for item {m.seq} of {n}"
            f, c, p1, p2, p3, p4, x, y, z = items[m.seq]
            self.conn.mav.mission_item_int_send(self.target, 1, m.seq, f, c, 1 if m.seq == 0 else 0, 1,
                                                p1, p2, p3, p4, x, y, z, mission_type)

    def download(self, mission_type: int = 0, timeout: float = 2.0) -> list:
        for _ in range(3):
            self.conn.mav.mission_request_list_send(self.target, 1, mission_type)
            cnt = self.recv(("MISSION_COUNT",), timeout)
            if cnt is not None:
                break
        else:
            raise AssertionError("no MISSION_COUNT")
        items = []
        for seq in range(cnt.count):
            for _ in range(3):
                self.conn.mav.mission_request_int_send(self.target, 1, seq, mission_type)
                it = self.recv(("MISSION_ITEM_INT",), timeout, cond=lambda i, s=seq: i.seq == s)
                if it is not None:
                    items.append(it)
                    break
            else:
                raise AssertionError(f"no MISSION_ITEM_INT {seq}")
        self.conn.mav.mission_ack_send(self.target, 1, 0, mission_type)
        return items


def square_mission(home, takeoff_m: float = TAKEOFF_M, points=SQUARE, hold_s: float = 1.0) -> list[tuple]:
    """NAV_TAKEOFF, one NAV_WAYPOINT per (north, east, height) point (frame GLOBAL_RELATIVE_ALT_INT, hold
    ``hold_s``), NAV_LAND "here" (lat = lon = 0): ``Gcs.upload`` rows."""
    rows = [(mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, takeoff_m)]
    for n, e, h in points:
        lat, lon = geo.offset_to_latlon(home, n, e)
        rows.append((mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, hold_s, 0, 0, math.nan,
                     int(round(lat * 1e7)), int(round(lon * 1e7)), h))
    rows.append((mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0.0))
    return rows


def landed_and_disarmed(g: Gcs, airborne: list[bool]) -> bool:
    """True once the vehicle, having flown, is disarmed and on the ground (``airborne`` is a 1-list flag)."""
    if g.armed and g.landed_state not in (0, LANDED_ON_GROUND):
        airborne[0] = True
    return airborne[0] and not g.armed and g.landed_state == LANDED_ON_GROUND


def sim_reach_report(reached, targets: dict[int, tuple[float, float]], truth: Truth | None):
    """Per waypoint: (seq, telemetry error m, truth error m or None) from MISSION_ITEM_REACHED records."""
    rows = {}
    for seq, t_s, ned in reached:
        if seq in targets and seq not in rows:
            tr = horiz(truth.at(t_s), targets[seq]) if truth is not None else None
            rows[seq] = (seq, horiz(ned, targets[seq]), tr)
    return [rows.get(s, (s, None, None)) for s in sorted(targets)]


def wpl_mission(home, takeoff_m: float = TAKEOFF_M, points=SQUARE, hold_s: float = 1.0) -> tuple[str, dict]:
    """The square as a QGC WPL 110 file (what MAVProxy ``wp load`` reads: home at seq 0, NAV_TAKEOFF, one
    NAV_WAYPOINT per point, NAV_LAND here) and the waypoint targets {seq: (north, east)} in m from home."""
    lat0, lon0, alt0 = home
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{lat0:.8f}\t{lon0:.8f}\t{alt0:.3f}\t1",
             f"1\t0\t3\t22\t0\t0\t0\tnan\t0\t0\t{takeoff_m:.3f}\t1"]
    targets = {}
    for k, (n, e, h) in enumerate(points, start=2):
        lat, lon = geo.offset_to_latlon(home, n, e)
        lines.append(f"{k}\t0\t3\t16\t{hold_s:g}\t0\t0\tnan\t{lat:.8f}\t{lon:.8f}\t{h:.3f}\t1")
        targets[k] = geo.latlon_to_offset(home, round(lat, 8), round(lon, 8))
    lines.append(f"{len(points) + 2}\t0\t3\t21\t0\t0\t0\tnan\t0\t0\t0\t1")
    return "\n".join(lines) + "\n", targets


def assert_mission_flown(reached, targets: dict[int, tuple[float, float]], truth: Truth, client: str,
                         final_tm=None) -> list:
    """Issue 8's pass rule: every waypoint reached (MISSION_ITEM_REACHED) within TOL_M horizontally, judged on
    the flight record's truth at the simulation time of the report (and on the vehicle's telemetry, when
    it was recorded), in mission order; touchdown within TOL_M of the last waypoint (truth).  Returns the
    per-waypoint report."""
    report = sim_reach_report(reached, targets, truth)
    missing = [s for s, a, _ in report if a is None]
    assert not missing, f"{client}: waypoints never reached: {missing} (reached {[r[0] for r in reached]})"
    for seq, err_tm, err_truth in report:
        if math.isfinite(err_tm):
            assert err_tm < TOL_M, f"{client}: waypoint {seq}: {err_tm:.3f} m from it (telemetry) when reached"
        assert err_truth < TOL_M, f"{client}: waypoint {seq}: {err_truth:.3f} m from it (truth) when reached"
    seqs = [s for s, _, _ in reached if s in targets]
    assert seqs == sorted(seqs), f"{client}: waypoints reached out of order: {seqs}"
    last = targets[max(targets)]
    if final_tm is not None:
        assert horiz(final_tm, last) < TOL_M, f"{client}: at rest {final_tm} (telemetry) vs last waypoint {last}"
    assert horiz(truth.final(), last) < TOL_M, f"{client}: touchdown {truth.final()} vs last waypoint {last}"
    assert truth.max_height() > 3.0, f"{client}: never climbed to the 3-4 m legs"
    assert truth.ned[-1, 2] > truth.ned[:, 2].min() + 2.5, f"{client}: not back on the ground"
    return report


def mavproxy_exe() -> str | None:
    import shutil

    exe = BIN / "mavproxy.py"
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")
