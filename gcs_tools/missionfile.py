"""Mission files: QGC WPL 110, QGroundControl ``.plan`` and ``mars-gcs`` offsets.

All three load into a list of ``Item`` (one MAVLink mission item each, global coordinates in degrees as
``lat``/``lon``, altitude in metres as the frame says); offsets files need the vehicle's home to become items
(``Offsets.to_items(home)``), because they are written as north/east/up metres from home on the Mars sphere:
Earth-built ground stations would convert metres to degrees with Earth's radius and put a Mars waypoint 1.9x
too far away.

Formats:

- **QGC WPL 110** (MAVProxy ``wp load``/``wp save``, QGC's legacy text): a first line ``QGC WPL 110``, then one
  tab-separated line per item: ``seq current frame command p1 p2 p3 p4 lat lon alt autocontinue``.  By
  convention seq 0 is home.
- **QGC .plan** (JSON, ``fileType: Plan``): ``mission.items`` of ``SimpleItem`` (``command``, ``frame``,
  ``params`` [p1..p4, lat, lon, alt] with null for unset, ``autoContinue``), ``plannedHomePosition``.  Complex
  items (surveys, structure scans) are refused: the vehicle flies simple items only.
- **offsets** (``.txt``/``.offsets``; first line ``MARS-GCS OFFSETS 1``): one command per line, ``#`` comments::

      takeoff UP                      climb to UP m above home
      waypoint NORTH EAST UP [HOLD]   fly to NORTH, EAST m from home at UP m (hold HOLD s there)
      loiter NORTH EAST UP SECONDS    fly there and hold SECONDS
      speed MPS                       change the horizontal speed
      land                            land where the vehicle is
      rtl                             return home and land
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

from . import geo

# MAV_CMD / MAV_FRAME numbers used here
NAV_WAYPOINT, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 19, 20, 21, 22
DO_CHANGE_SPEED, DO_JUMP = 178, 177
FRAME_GLOBAL, FRAME_LOCAL_NED, FRAME_MISSION, FRAME_GLOBAL_REL = 0, 1, 2, 3
FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 5, 6
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT, 10, 11)
POSITION_COMMANDS = (NAV_WAYPOINT, 17, 18, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF)
OFFSETS_HEADER = "MARS-GCS OFFSETS 1"


class MissionFileError(ValueError):
    pass


@dataclass(frozen=True)
class Item:
    seq: int
    command: int
    frame: int = FRAME_GLOBAL_REL
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    lat: float = 0.0    # deg (global frames) or north m (local)
    lon: float = 0.0    # deg or east m
    alt: float = 0.0    # m

    @property
    def is_position(self) -> bool:
        return self.command in POSITION_COMMANDS and not (self.command in (NAV_LAND, NAV_TAKEOFF)
                                                          and self.lat == 0.0 and self.lon == 0.0)


@dataclass
class Mission:
    items: list[Item]
    home: tuple[float, float, float] | None = None   # lat, lon, alt from the file, if it says
    home_at_seq0: bool = False                        # WPL convention: item 0 is home, not a waypoint

    def renumbered(self) -> Mission:
        return Mission([replace(it, seq=i) for i, it in enumerate(self.items)], self.home, self.home_at_seq0)


def _num(text: str, what: str, line: int) -> float:
    try:
        v = float(text)
    except ValueError:
        raise MissionFileError(f"line {line}: {what} {text!r} is not a number") from None
    return v


def _int(text: str, what: str, line: int) -> int:
    v = _num(text, what, line)
    if not math.isfinite(v) or v != int(v):
        raise MissionFileError(f"line {line}: {what} {text!r} is not an integer")
    return int(v)


def _check_item(it: Item, where: str) -> None:
    if it.frame in GLOBAL_FRAMES and it.is_position:
        if not (math.isfinite(it.lat) and -90.0 <= it.lat <= 90.0):
            raise MissionFileError(f"{where}: latitude {it.lat} outside [-90, 90]")
        if not (math.isfinite(it.lon) and -180.0 <= it.lon <= 180.0):
            raise MissionFileError(f"{where}: longitude {it.lon} outside [-180, 180]")
    if not math.isfinite(it.alt):
        raise MissionFileError(f"{where}: altitude is not a finite number")


def parse_wpl(text: str) -> Mission:
    lines = text.splitlines()
    if not lines or not lines[0].strip().startswith("QGC WPL"):
        raise MissionFileError("line 1: not a QGC WPL file (expected 'QGC WPL 110')")
    if lines[0].split()[-1] != "110":
        raise MissionFileError(f"line 1: unsupported WPL version {lines[0].split()[-1]!r} (only 110)")
    items = []
    for n, raw in enumerate(lines[1:], start=2):
        if not raw.strip():
            continue
        f = raw.split("\t") if "\t" in raw else raw.split()
        if len(f) != 12:
            raise MissionFileError(f"line {n}: expected 12 fields, found {len(f)}")
        it = Item(seq=_int(f[0], "seq", n), current=_int(f[1], "current", n), frame=_int(f[2], "frame", n),
                  command=_int(f[3], "command", n), param1=_num(f[4], "param1", n),
                  param2=_num(f[5], "param2", n), param3=_num(f[6], "param3", n), param4=_num(f[7], "param4", n),
                  lat=_num(f[8], "latitude", n), lon=_num(f[9], "longitude", n), alt=_num(f[10], "altitude", n),
                  autocontinue=_int(f[11], "autocontinue", n))
        if it.seq != len(items):
            raise MissionFileError(f"line {n}: seq {it.seq} out of order (expected {len(items)})")
        _check_item(it, f"line {n}")
        items.append(it)
    if not items:
        raise MissionFileError("the WPL file holds no mission items")
    home = (items[0].lat, items[0].lon, items[0].alt) if items[0].frame == FRAME_GLOBAL else None
    return Mission(items, home, home_at_seq0=True)


def write_wpl(m: Mission) -> str:
    out = ["QGC WPL 110"]
    for it in m.items:
        out.append("\t".join([str(it.seq), str(it.current), str(it.frame), str(it.command),
                              *(f"{v:.8g}" for v in (it.param1, it.param2, it.param3, it.param4)),
                              f"{it.lat:.8f}", f"{it.lon:.8f}", f"{it.alt:.6f}", str(it.autocontinue)]))
    return "\n".join(out) + "\n"


def parse_plan(text: str) -> Mission:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionFileError(f"not a .plan file: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    if not isinstance(d, dict) or d.get("fileType") != "Plan" or not isinstance(d.get("mission"), dict):
        raise MissionFileError("not a .plan file: needs \"fileType\": \"Plan\" and a \"mission\" object")
    mis = d["mission"]
    raw_items = mis.get("items")
    if not isinstance(raw_items, list):
        raise MissionFileError(".plan: mission.items must be a list")
    items = []
    for i, ri in enumerate(raw_items):
        where = f".plan mission item {i}"
        if not isinstance(ri, dict):
            raise MissionFileError(f"{where}: not an object")
        if ri.get("type") != "SimpleItem":
            raise MissionFileError(f"{where}: type {ri.get('type')!r} not supported (only SimpleItem)")
        p = ri.get("params")
        if not isinstance(p, list) or len(p) != 7:
            raise MissionFileError(f"{where}: params must be a list of 7 numbers or nulls")
        try:
            vals = [math.nan if v is None else float(v) for v in p]
            cmd, frame = int(ri["command"]), int(ri.get("frame", FRAME_GLOBAL_REL))
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFileError(f"{where}: {exc!r}") from None
        it = Item(seq=len(items), command=cmd, frame=frame, autocontinue=int(bool(ri.get("autoContinue", True))),
                  param1=vals[0], param2=vals[1], param3=vals[2], param4=vals[3],
                  lat=0.0 if math.isnan(vals[4]) else vals[4], lon=0.0 if math.isnan(vals[5]) else vals[5],
                  alt=0.0 if math.isnan(vals[6]) else vals[6])
        _check_item(it, where)
        items.append(it)
    home = mis.get("plannedHomePosition")
    if home is not None:
        try:
            home = tuple(float(v) for v in home)
            assert len(home) == 3
        except (TypeError, ValueError, AssertionError):
            raise MissionFileError(".plan: plannedHomePosition must be [lat, lon, alt]") from None
    if not items:
        raise MissionFileError("the .plan file holds no mission items")
    return Mission(items, home)


def write_plan(m: Mission) -> str:
    items = [{"type": "SimpleItem", "autoContinue": bool(it.autocontinue), "command": it.command,
              "doJumpId": it.seq + 1, "frame": it.frame,
              "params": [None if isinstance(v, float) and math.isnan(v) else v
                         for v in (it.param1, it.param2, it.param3, it.param4, it.lat, it.lon, it.alt)]}
             for it in m.items]
    return json.dumps({"fileType": "Plan", "version": 1, "groundStation": "mars-gcs",
                       "mission": {"version": 2, "firmwareType": 0, "vehicleType": 3, "items": items,
                                   "plannedHomePosition": list(m.home) if m.home else [0, 0, 0]},
                       "geoFence": {"version": 2, "circles": [], "polygons": []},
                       "rallyPoints": {"version": 2, "points": []}}, indent=2) + "\n"


@dataclass(frozen=True)
class OffsetStep:
    kind: str                 # takeoff | waypoint | loiter | speed | land | rtl
    north: float = 0.0
    east: float = 0.0
    up: float = 0.0
    value: float = 0.0        # hold / loiter seconds, speed m/s


@dataclass
class Offsets:
    steps: list[OffsetStep]

    def to_items(self, home: tuple[float, float, float], radius_m: float = geo.MARS_RADIUS_M) -> Mission:
        """Items in frame GLOBAL_RELATIVE_ALT (3), converted on the Mars sphere about ``home``."""
        items: list[Item] = []
        for s in self.steps:
            seq = len(items)
            if s.kind in ("waypoint", "loiter"):
                lat, lon = geo.offset_to_latlon(home, s.north, s.east, radius_m)
                cmd = NAV_WAYPOINT if s.kind == "waypoint" else NAV_LOITER_TIME
                items.append(Item(seq, cmd, param1=s.value, lat=lat, lon=lon, alt=s.up,
                                  param4=math.nan if s.kind == "waypoint" else 0.0))
            elif s.kind == "takeoff":
                items.append(Item(seq, NAV_TAKEOFF, alt=s.up))
            elif s.kind == "speed":
                items.append(Item(seq, DO_CHANGE_SPEED, frame=FRAME_MISSION, param1=1.0, param2=s.value,
                                  param3=-1.0))
            elif s.kind == "land":
                items.append(Item(seq, NAV_LAND))
            elif s.kind == "rtl":
                items.append(Item(seq, NAV_RTL, frame=FRAME_MISSION))
        return Mission(items, home)


_OFFSET_ARGS = {"takeoff": 1, "waypoint": (3, 4), "loiter": 4, "speed": 1, "land": 0, "rtl": 0}


def parse_offsets(text: str) -> Offsets:
    lines = text.splitlines()
    if not lines or lines[0].strip() != OFFSETS_HEADER:
        raise MissionFileError(f"line 1: not an offsets file (expected {OFFSETS_HEADER!r})")
    steps = []
    for n, raw in enumerate(lines[1:], start=2):
        body = raw.split("#", 1)[0].split()
        if not body:
            continue
        kind, args = body[0].lower(), body[1:]
        if kind not in _OFFSET_ARGS:
            raise MissionFileError(f"line {n}: unknown command {body[0]!r} (one of {', '.join(_OFFSET_ARGS)})")
        want = _OFFSET_ARGS[kind]
        ok = len(args) in want if isinstance(want, tuple) else len(args) == want
        if not ok:
            n_want = " or ".join(str(w) for w in want) if isinstance(want, tuple) else str(want)
            raise MissionFileError(f"line {n}: {kind} takes {n_want} numbers, found {len(args)}")
        v = [_num(a, f"{kind} argument", n) for a in args]
        if not all(math.isfinite(x) for x in v):
            raise MissionFileError(f"line {n}: {kind} arguments must be finite")
        if kind == "takeoff":
            if v[0] <= 0:
                raise MissionFileError(f"line {n}: takeoff height must be positive")
            steps.append(OffsetStep(kind, up=v[0]))
        elif kind in ("waypoint", "loiter"):
            if v[2] <= 0:
                raise MissionFileError(f"line {n}: {kind} height must be positive (m above home)")
            hold = v[3] if len(v) > 3 else 0.0
            if hold < 0:
                raise MissionFileError(f"line {n}: hold time must not be negative")
            steps.append(OffsetStep(kind, v[0], v[1], v[2], hold))
        elif kind == "speed":
            if v[0] <= 0:
                raise MissionFileError(f"line {n}: speed must be positive")
            steps.append(OffsetStep(kind, value=v[0]))
        else:
            steps.append(OffsetStep(kind))
    if not steps:
        raise MissionFileError("the offsets file holds no commands")
    return Offsets(steps)


def load(path: str | Path) -> Mission | Offsets:
    """A mission file of any of the three formats, by content (not by name)."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFileError(f"cannot read mission file {path}: {exc}") from None
    head = text.lstrip()[:64]
    try:
        if head.startswith("QGC WPL"):
            return parse_wpl(text)
        if head.startswith("{"):
            return parse_plan(text)
        if head.startswith(OFFSETS_HEADER):
            return parse_offsets(text)
    except MissionFileError as exc:
        raise MissionFileError(f"{path}: {exc}") from None
    raise MissionFileError(f"{path}: not a mission file (expected QGC WPL 110, a QGC .plan or "
                           f"'{OFFSETS_HEADER}')")


def save(m: Mission, path: str | Path) -> None:
    text = write_plan(m) if str(path).endswith(".plan") else write_wpl(m)
    Path(path).write_text(text, encoding="utf-8")
