"""``mars-gcs fly``: upload a mission, arm, AUTO, follow it to the landing, report each waypoint.

Positions are judged from the vehicle's own telemetry (LOCAL_POSITION_NED, metres from home) at the moment it
reports MISSION_ITEM_REACHED; waypoints are converted from latitude/longitude to home-relative metres on the
Mars sphere (``gcs_tools/geo.py``).  Times in the report are the vehicle's (``time_boot_ms``, simulation time).
"""

from __future__ import annotations

import math
import sys
import time

from . import geo, missionfile
from .mav import GcsError, Vehicle
from .missionfile import GLOBAL_FRAMES, NAV_LAND, NAV_LOITER_TIME, NAV_WAYPOINT, Item, Mission, Offsets

LANDED_ON_GROUND = 1


def prepare(vehicle: Vehicle, path: str) -> tuple[list[Item], tuple[float, float, float], bool]:
    """(items to upload, home, whether item 0 is a home placeholder) for a mission file."""
    m = missionfile.load(path)
    home = vehicle.home()
    if isinstance(m, Offsets):
        m = m.to_items(home)
    assert isinstance(m, Mission)
    m = m.renumbered()
    return m.items, home, m.home_at_seq0


def waypoint_ned(it: Item, home) -> tuple[float, float] | None:
    if it.command not in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LAND):
        return None
    if it.frame in GLOBAL_FRAMES:
        if it.lat == 0.0 and it.lon == 0.0:
            return None      # "here": no fixed point
        return geo.latlon_to_offset(home, it.lat, it.lon)
    if it.frame == missionfile.FRAME_LOCAL_NED:
        return it.lat, it.lon
    return None


class Progress:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and total > 0
        self.last = 0.0

    def show(self, done: int, text: str, force: bool = False) -> None:
        if not self.enabled or (not force and time.monotonic() - self.last < 0.25):
            return
        self.last = time.monotonic()
        w = 24
        k = int(w * done / self.total)
        sys.stderr.write(f"\r[{'#' * k}{'.' * (w - k)}] {done}/{self.total} waypoints  {text}\033[K")
        sys.stderr.flush()

    def end(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def fly(vehicle: Vehicle, path: str, timeout_s: float = 900.0, progress: bool = True) -> dict:
    items, home, home_at_seq0 = prepare(vehicle, path)
    targets = {}
    for it in items:
        if home_at_seq0 and it.seq == 0:
            continue
        p = waypoint_ned(it, home)
        if p is not None:
            targets[it.seq] = p
    vehicle.upload(items)
    vehicle.pump()                   # what is waiting (the upload's ACK is in); no fixed wait
    ack = vehicle.arm_when_ready()
    if not ack.ok:
        raise GcsError(f"arming refused ({ack.name}): {'; '.join(vehicle.statustext[-2:]) or 'no reason given'}")
    t_arm = vehicle.time_boot_s
    ack = vehicle.set_mode("AUTO")
    if not ack.ok:
        raise GcsError(f"mode AUTO refused ({ack.name}): {'; '.join(vehicle.statustext[-2:])}")
    bar = Progress(len(targets), progress)
    reached: dict[int, float] = {}
    seen_reached = 0
    airborne = False
    end = time.monotonic() + timeout_s
    last_hb = time.monotonic()
    landed = disarmed = False
    t_landed = None
    while time.monotonic() < end:
        m = vehicle.recv(None, 0.5)
        if m is not None and m.get_type() == "HEARTBEAT":
            last_hb = time.monotonic()
        if time.monotonic() - last_hb > 5.0:
            raise GcsError("vehicle heartbeat lost for 5 s")
        while seen_reached < len(vehicle.reached):
            seq, _ = vehicle.reached[seen_reached]
            seen_reached += 1
            lp = vehicle.last.get("LOCAL_POSITION_NED")
            if seq in targets and lp is not None and seq not in reached:
                reached[seq] = math.hypot(lp.x - targets[seq][0], lp.y - targets[seq][1])
        ls = vehicle.landed_state
        if vehicle.armed and ls not in (0, LANDED_ON_GROUND):
            airborne = True
        lp = vehicle.last.get("LOCAL_POSITION_NED")
        alt = -lp.z if lp is not None else float("nan")
        bar.show(len(reached), f"{vehicle.mode:<7} alt {alt:5.1f} m  t {vehicle.time_boot_s - t_arm:6.1f} s")
        if airborne and not vehicle.armed and ls in (0, LANDED_ON_GROUND):
            landed, disarmed, t_landed = True, True, vehicle.time_boot_s
            break
    bar.show(len(reached), f"{vehicle.mode:<7} done", force=True)
    bar.end()
    vehicle.pump_sim(0.3, 0.3)       # the position after the disarm: 0.3 s of the vehicle's time (<= 0.3 s wall)
    lp = vehicle.last.get("LOCAL_POSITION_NED")
    final = (lp.x, lp.y) if lp is not None else (math.nan, math.nan)
    last_target = targets[max(targets)] if targets else (0.0, 0.0)
    rows = [{"seq": seq, "reached": seq in reached, "error_m": reached.get(seq)} for seq in sorted(targets)]
    out = {
        "mission": str(path),
        "reached": rows,
        "landed": landed,
        "disarmed": disarmed or not vehicle.armed,
        "landing_error_m": math.hypot(final[0] - last_target[0], final[1] - last_target[1]),
        "final_position_ned": list(final),
        "flight_time_s": (t_landed - t_arm) if t_landed is not None else vehicle.time_boot_s - t_arm,
        "sim_time_s": vehicle.time_boot_s,     # the vehicle's simulated time now (its start-up included)
        "statustext": vehicle.statustext[-20:],
        "timed_out": not landed,
    }
    out["ok"] = bool(rows and all(r["reached"] for r in rows) and landed and out["disarmed"])
    return out


def report(res: dict) -> str:
    lines = [f"mission {res['mission']}: {'OK' if res['ok'] else 'FAILED'}",
             " seq  reached  error (m)"]
    for r in res["reached"]:
        e = f"{r['error_m']:.3f}" if r["error_m"] is not None else "-"
        lines.append(f"{r['seq']:4d}  {'yes' if r['reached'] else 'NO ':>7}  {e:>9}")
    lines.append(f"landed {res['landed']}, disarmed {res['disarmed']}, landing error "
                 f"{res['landing_error_m']:.3f} m, flight time {res['flight_time_s']:.1f} s (simulated)")
    return "\n".join(lines)
