"""Mission items: what the executor supports, validation with MAV_MISSION_RESULT codes, item positions.

Frames (MAV_FRAME): 0 GLOBAL and 5 GLOBAL_INT (altitude above the home reference datum, as the geodesy's
``alt_m``), 3 GLOBAL_RELATIVE_ALT and 6 GLOBAL_RELATIVE_ALT_INT (height above home), 10 GLOBAL_TERRAIN_ALT and
11 GLOBAL_TERRAIN_ALT_INT (height above the terrain, taken as flat at home's level: the vehicle has no terrain
map), 1 LOCAL_NED (x north, y east in metres x 1e4, z down in metres, from home), 2 MISSION (only for items
without a position: DO_*).  In a global frame lat = lon = 0 means "here" (ArduPilot's convention: the
horizontal position the vehicle is at when the item starts; the altitude still applies).  Heights are of the
centre of mass above home's ground (NED z = -height).

Seq 0 (the rule, ``is_home_item``): MAVProxy and QGC WPL files put home at seq 0 as a NAV_WAYPOINT, and
ArduPilot always skips seq 0; MAVSDK's first waypoint is seq 0 and must be flown.  Here seq 0 is skipped only
if it is a NAV_WAYPOINT whose height above home is below ``MIS_HOME_H`` (1 m): a ground-level waypoint is never
something to fly to (MAVSDK waypoints are airborne), and a home entry is at ground level; or if it carries the
WPL home line's signature (absolute-altitude frame 0/5 with current = 1: a file written for a home at another
altitude still loads; MAVSDK uses frame 6).  A home entry's altitude is not checked against the fence.
"""

from __future__ import annotations

import math

from ..geodesy import Home
from ..vehicle_api import MissionItem, MissionResult

# MAV_CMD
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
NAV_DELAY = 93          # MAVSDK sends one after a MissionItem with loiter_time_s
DO_JUMP, DO_CHANGE_SPEED = 177, 178
FENCE_RETURN_POINT = 5000  # MAVProxy's `fence load` of a legacy point file sends it first: stored, not used
FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT = 5001, 5002, 5003, 5004
RALLY_POINT = 5100
NAV_COMMANDS = (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF, NAV_DELAY)
MISSION_COMMANDS = NAV_COMMANDS + (DO_JUMP, DO_CHANGE_SPEED)
FENCE_COMMANDS = (FENCE_RETURN_POINT, FENCE_POLY_IN, FENCE_POLY_OUT, FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT)
COMMAND_NAMES = {93: "NAV_DELAY", 16: "NAV_WAYPOINT", 19: "NAV_LOITER_TIME", 20: "NAV_RETURN_TO_LAUNCH", 21: "NAV_LAND",
                 22: "NAV_TAKEOFF", 177: "DO_JUMP", 178: "DO_CHANGE_SPEED", 5000: "FENCE_RETURN_POINT",
                 5001: "FENCE_POLYGON_INCLUSION",
                 5002: "FENCE_POLYGON_EXCLUSION", 5003: "FENCE_CIRCLE_INCLUSION", 5004: "FENCE_CIRCLE_EXCLUSION",
                 5100: "RALLY_POINT"}

# MAV_FRAME
GLOBAL_ABS = (0, 5)
GLOBAL_REL = (3, 6, 10, 11)
GLOBAL_FRAMES = GLOBAL_ABS + GLOBAL_REL
LOCAL_NED, FRAME_MISSION = 1, 2

# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, INVALID = 0, 1, 2, 3, 5
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM4 = 6, 7, 9
INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7, INVALID_SEQUENCE = 10, 11, 12, 13



def _name(cmd: int) -> str:
    return COMMAND_NAMES.get(cmd, f"command {cmd}")


def _fin(v: float) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def item_position(item: MissionItem, home: Home, here: tuple[float, float]) -> tuple[float, float, float]:
    """NED (m, from home) of a positioned item; ``here`` is the (north, east) used for lat = lon = 0."""
    f = item.frame
    if f == LOCAL_NED:
        return item.x * 1e-4, item.y * 1e-4, float(item.z)
    if item.x == 0 and item.y == 0:
        n, e = here
    else:
        n, e, _ = home.to_ned(item.x * 1e-7, item.y * 1e-7, home.alt_m)
    d = -(float(item.z) - home.alt_m) if f in GLOBAL_ABS else -float(item.z)
    return n, e, d


def item_height(item: MissionItem, home: Home) -> float:
    """Height above home (m) of an item's altitude field, in its frame."""
    if item.frame == LOCAL_NED:
        return -float(item.z)
    if item.frame in GLOBAL_ABS:
        return float(item.z) - home.alt_m
    return float(item.z)


def is_home_item(item: MissionItem, home: Home, params) -> bool:
    """Seq 0 is the home entry of a WPL/QGC file (skipped in AUTO): see the module docstring."""
    if item.seq != 0 or item.command != NAV_WAYPOINT:
        return False
    if item.frame in GLOBAL_ABS and item.current == 1:
        return True          # the WPL home line's signature ("0 1 0 16 ..."), whatever altitude it carries
    return (_fin(item.z) and (item.frame in GLOBAL_FRAMES or item.frame == LOCAL_NED)
            and item_height(item, home) < params.home_item_height)


def _check_position(item: MissionItem, home: Home, params, need_alt: bool) -> MissionResult | None:
    cmd = _name(item.command)
    f = item.frame
    if f not in GLOBAL_FRAMES and f != LOCAL_NED:
        return MissionResult(UNSUPPORTED_FRAME, f"{cmd}: frame {f} unsupported (use 0, 3, 5, 6, 10, 11 or 1)")
    if f in GLOBAL_FRAMES:
        if not -900_000_000 <= item.x <= 900_000_000:
            return MissionResult(INVALID_PARAM5_X, f"{cmd}: latitude {item.x * 1e-7:g} deg outside +-90")
        if not -1_800_000_000 <= item.y <= 1_800_000_000:
            return MissionResult(INVALID_PARAM6_Y, f"{cmd}: longitude {item.y * 1e-7:g} deg outside +-180")
    if not need_alt:
        return None
    if not _fin(item.z):
        return MissionResult(INVALID_PARAM7, f"{cmd}: altitude is not a number")
    h = item_height(item, home)
    if h < 0.0:
        return MissionResult(INVALID_PARAM7, f"{cmd}: altitude {h:.2f} m below home's ground")
    if params.fence_enable and h > params.fence_alt_max:
        return MissionResult(INVALID_PARAM7, f"{cmd}: altitude {h:.1f} m above the fence "
                                             f"(FENCE_ALT_MAX {params.fence_alt_max:g} m)")
    if h > params.alt_max:
        return MissionResult(INVALID_PARAM7, f"{cmd}: altitude {h:.1f} m above the vehicle's limit "
                                             f"(NAV_ALT_MAX {params.alt_max:g} m)")
    if params.fence_enable and not (f in GLOBAL_FRAMES and item.x == 0 and item.y == 0):
        n, e, _ = item_position(item, home, (0.0, 0.0))
        r = math.hypot(n, e)
        if r > params.fence_radius:
            return MissionResult(INVALID_PARAM5_X, f"{cmd}: {r:.0f} m from home, beyond the fence "
                                                   f"(FENCE_RADIUS {params.fence_radius:g} m)")
    return None


def validate_item(item: MissionItem, home: Home, params) -> MissionResult:
    """One item on its own (sequence and jump targets are checked on the whole list by ``validate_list``)."""
    mt = item.mission_type
    cmd = item.command
    if mt == 1:
        if cmd not in FENCE_COMMANDS:
            return MissionResult(UNSUPPORTED, f"fence: {_name(cmd)} is not a fence item")
        if cmd in (FENCE_POLY_IN, FENCE_POLY_OUT) and not (_fin(item.param1) and item.param1 >= 3):
            return MissionResult(INVALID_PARAM1, f"{_name(cmd)}: vertex count {item.param1!r} < 3")
        if cmd in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT) and not (_fin(item.param1) and item.param1 >= 0):
            return MissionResult(INVALID_PARAM1, f"{_name(cmd)}: radius {item.param1!r} m must be >= 0 "
                                                 "(0: no circle)")
        if item.frame not in GLOBAL_FRAMES:
            return MissionResult(UNSUPPORTED_FRAME, f"{_name(cmd)}: frame {item.frame} unsupported (global)")
        return _check_position(item, home, params, False) or MissionResult(ACCEPTED)
    if mt == 2:
        if cmd != RALLY_POINT:
            return MissionResult(UNSUPPORTED, f"rally: {_name(cmd)} is not a rally point")
        return _check_position(item, home, params, True) or MissionResult(ACCEPTED)
    if mt != 0:
        return MissionResult(INVALID, f"mission type {mt} unknown")
    if cmd not in MISSION_COMMANDS:
        return MissionResult(UNSUPPORTED, f"{_name(cmd)} unsupported")
    name = _name(cmd)
    if cmd == NAV_WAYPOINT:
        if _fin(item.param1) and item.param1 < 0:
            return MissionResult(INVALID_PARAM1, f"{name}: hold time {item.param1:g} s < 0")
        if _fin(item.param2) and item.param2 < 0:
            return MissionResult(INVALID_PARAM2, f"{name}: acceptance radius {item.param2:g} m < 0")
        if is_home_item(item, home, params):
            return _check_position(item, home, params, False) or MissionResult(ACCEPTED)
        return _check_position(item, home, params, True) or MissionResult(ACCEPTED)
    if cmd == NAV_LOITER_TIME:
        if not (_fin(item.param1) and item.param1 >= 0):
            return MissionResult(INVALID_PARAM1, f"{name}: time {item.param1!r} s must be a number >= 0")
        return _check_position(item, home, params, True) or MissionResult(ACCEPTED)
    if cmd == NAV_TAKEOFF:
        r = _check_position(item, home, params, True)
        if r is None and item_height(item, home) <= 0.0:
            r = MissionResult(INVALID_PARAM7, f"{name}: takeoff height must be above the ground")
        return r or MissionResult(ACCEPTED)
    if cmd == NAV_LAND:
        return _check_position(item, home, params, False) or MissionResult(ACCEPTED)
    if cmd == NAV_RETURN_TO_LAUNCH:
        return MissionResult(ACCEPTED)
    if cmd == NAV_DELAY:       # p1 seconds; p1 = -1 (wait for a time of day, p2-p4) has no clock to use here
        if not (_fin(item.param1) and item.param1 >= 0):
            return MissionResult(INVALID_PARAM1, f"{name}: delay {item.param1!r} s must be a number >= 0 "
                                                 "(time-of-day delays are not supported)")
        return MissionResult(ACCEPTED)
    if cmd == DO_CHANGE_SPEED:         # above the vehicle's limit: accepted, flown at the limit (speed_clamps)
        s = item.param2
        if _fin(s) and s != -1 and s <= 0:
            return MissionResult(INVALID_PARAM2, f"{name}: speed {s:g} m/s must be > 0 (-1: unchanged)")
        return MissionResult(ACCEPTED)
    # DO_JUMP
    if not (_fin(item.param1) and item.param1 >= 0 and item.param1 == int(item.param1)):
        return MissionResult(INVALID_PARAM1, f"{name}: target {item.param1!r} must be a sequence number")
    if not (_fin(item.param2) and item.param2 >= -1 and item.param2 == int(item.param2)):
        return MissionResult(INVALID_PARAM2, f"{name}: repeat count {item.param2!r} must be a whole number "
                                             ">= -1 (-1 forever)")
    return MissionResult(ACCEPTED)


def speed_limit(params) -> float:
    """The fastest cruise speed flown (m/s): NAV_VEL_MAX_XY; a faster speed change is clamped to it."""
    return float(params.vel_max_xy)


def speed_clamps(items: list[MissionItem], params) -> list[tuple[int, float]]:
    """(seq, speed) of the mission's DO_CHANGE_SPEED items above ``speed_limit`` (flown at the limit)."""
    top = speed_limit(params)
    return [(it.seq, float(it.param2)) for it in items
            if it.mission_type == 0 and it.command == DO_CHANGE_SPEED and _fin(it.param2) and it.param2 > top]


def validate_list(items: list[MissionItem], home: Home, params) -> MissionResult:
    """A whole upload: every item, sequence 0..n-1 in order, DO_JUMP targets inside and not themselves."""
    for i, it in enumerate(items):
        if it.seq != i:
            return MissionResult(INVALID_SEQUENCE, f"item {i} has seq {it.seq}")
        r = validate_item(it, home, params)
        if r.code != ACCEPTED:
            return MissionResult(r.code, f"item {i}: {r.text}")
        if it.mission_type == 0 and it.command == DO_JUMP:
            tgt = int(it.param1)
            if tgt >= len(items) or tgt == i:
                return MissionResult(INVALID_PARAM1, f"item {i}: DO_JUMP target {tgt} is not another item "
                                                     f"of the {len(items)}")
    return MissionResult(ACCEPTED)


class Fence:
    """Inclusion/exclusion polygons and circles from fence items (NED from home), on top of FENCE_RADIUS and
    FENCE_ALT_MAX.  ``breach(n, e)`` names the first zone violated, or ''.

    A circle of radius 0 is "no circle" (MAVSDK sends ``Circle(Point(0, 0), 0, INCLUSION)`` when a plan has
    none): stored and downloaded back as sent, never enforced.  FENCE_RETURN_POINT (5000, sent first by
    MAVProxy's ``fence load`` of a legacy point file) is stored and downloaded back but not used: a fence breach
    acts by FENCE_ACTION (RTL returns home, LAND lands where it is), never by flying to the return point."""

    def __init__(self, items: list[MissionItem], home: Home):
        self.zones: list[tuple[str, bool, object]] = []   # (kind, inclusion, geometry)
        i = 0
        while i < len(items):
            it = items[i]
            n, e, _ = item_position(it, home, (0.0, 0.0))
            if it.command == FENCE_RETURN_POINT:
                i += 1
                continue
            if it.command in (FENCE_CIRCLE_IN, FENCE_CIRCLE_OUT):
                if it.param1 > 0:          # radius 0: no circle
                    self.zones.append(("circle", it.command == FENCE_CIRCLE_IN, (n, e, float(it.param1))))
                i += 1
                continue
            k = int(it.param1)
            poly = [item_position(p, home, (0.0, 0.0))[:2] for p in items[i:i + k]]
            self.zones.append(("polygon", it.command == FENCE_POLY_IN, poly))
            i += max(k, 1)

    @staticmethod
    def _inside_poly(n: float, e: float, poly) -> bool:
        inside = False
        m = len(poly)
        for j in range(m):
            (n1, e1), (n2, e2) = poly[j], poly[(j + 1) % m]
            if (e1 > e) != (e2 > e) and n < n1 + (e - e1) * (n2 - n1) / (e2 - e1):
                inside = not inside
        return inside

    def breach(self, n: float, e: float) -> str:
        for kind, incl, g in self.zones:
            if kind == "circle":
                cn, ce, r = g
                inside = math.hypot(n - cn, e - ce) <= r
            else:
                inside = self._inside_poly(n, e, g)
            if inside != incl:
                return f"{'outside inclusion' if incl else 'inside exclusion'} {kind}"
        return ""


def check_fence_list(items: list[MissionItem]) -> MissionResult:
    """Polygon vertices come in runs of their declared count."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (FENCE_POLY_IN, FENCE_POLY_OUT):
            k = int(it.param1)
            run = items[i:i + k]
            if len(run) < k or any(p.command != it.command or int(p.param1) != k for p in run):
                return MissionResult(INVALID_PARAM1, f"fence item {i}: polygon of {k} vertices incomplete")
            i += k
        else:
            i += 1
    return MissionResult(ACCEPTED)
