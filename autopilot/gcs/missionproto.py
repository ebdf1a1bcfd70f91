"""The mission protocol, vehicle side, for mission types 0 MISSION, 1 FENCE and 2 RALLY (stored separately
by the navigator; ``nav.validate_item`` / ``nav.set_mission`` decide whether a type is stored or refused).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) per item -> MISSION_ITEM_INT (or the legacy float
MISSION_ITEM, converted; after one, requests go out as legacy MISSION_REQUEST) -> MISSION_ACK.
* The item with the expected seq is accepted whenever it arrives (also before it was requested).
* A repeated MISSION_COUNT (same client, type and count) during the upload continues it: the expected item
  is requested again (a lossy link made the client resend it; starting over would make each loss cost the
  whole upload).
* Any other item is ignored.  The expected one is requested again, except after a duplicate of the item just
  accepted (expected - 1): the request for the expected one is then already on its way, and answering every
  duplicate with a request would double the traffic for the rest of the upload.
* Each item is checked with ``nav.validate_item``; a refusal ends the upload with that MAV_MISSION_RESULT
  (and a STATUSTEXT saying why).  The navigator's mission is replaced (``nav.set_mission``) only once every
  item is in: a partial or refused upload leaves the old mission flying.  Count 0 clears.
* Timeouts are NETWORK timeouts on the wall clock (the only wall-clock use besides link loss): a request
  unanswered for ``timeout_s`` (the endpoint's 250 ms: PX4's retry timeout; MAVSDK waits only a few times
  its own 0.5 s for the next request, so a slower re-request loses uploads on a lossy link) is sent again, up
  to ``retries`` (20: 5 s without progress, PX4's protocol timeout) times, then the upload is cancelled
  (MISSION_ACK OPERATION_CANCELLED + STATUSTEXT) and the protocol is idle again.
* A repeat of the last item after the final ACK (the client missed the ACK) gets the ACK again.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT (of a snapshot taken then) -> MISSION_REQUEST_INT /
MISSION_REQUEST per item -> MISSION_ITEM_INT / MISSION_ITEM.  Requests are answered statelessly from the
snapshot, so pipelined or repeated requests are fine; a client's final MISSION_ACK is optional.
Clear: MISSION_CLEAR_ALL (type 255 = all three) -> MISSION_ACK.  MISSION_SET_CURRENT -> MISSION_CURRENT.

Guided items (ArduPilot's convention, what MAVProxy's ``guided`` and ``changealt`` send): a MISSION_ITEM(_INT)
of type MISSION with ``current`` 2 outside an upload is a GUIDED goto to its position, ``current`` 3 a change of
the guided altitude only; answered with one MISSION_ACK (ACCEPTED, or ERROR with a STATUSTEXT saying why).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..vehicle_api import MissionItem, MissionResult, VehicleCommands
from .mavio import mavlink

M = mavlink
ACCEPTED = M.MAV_MISSION_ACCEPTED
TYPES = (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY)
TYPE_ALL = M.MAV_MISSION_TYPE_ALL
MAX_ITEMS = 700

# frames whose x/y are latitude/longitude (degE7 in MISSION_ITEM_INT); every other frame carries metres x 1e4
_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_INT,
                  M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                  M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, M.MAV_FRAME_MISSION}


def _xy_scale(frame: int) -> float:
    return 1e7 if frame in _GLOBAL_FRAMES else 1e4


def item_from_int(m: Any) -> MissionItem:
    return MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3,
                       m.param4, int(m.x), int(m.y), float(m.z), m.mission_type)


def item_from_float(m: Any) -> MissionItem:
    """Legacy MISSION_ITEM (float x/y): lat/lon deg -> degE7, local metres -> m x 1e4."""
    s = _xy_scale(m.frame)
    x = int(round(m.x * s)) if math.isfinite(m.x) else 0
    y = int(round(m.y * s)) if math.isfinite(m.y) else 0
    return MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3,
                       m.param4, x, y, float(m.z), m.mission_type)


@dataclass
class _Upload:
    mission_type: int
    count: int
    partner: tuple[int, int]
    items: list[MissionItem] = field(default_factory=list)
    legacy: bool = False
    last_request: float = 0.0
    retries: int = 0

    @property
    def expected(self) -> int:
        return len(self.items)


@dataclass
class _Done:
    mission_type: int
    count: int
    partner: tuple[int, int]
    result: int


class MissionProtocol:
    def __init__(self, nav: VehicleCommands, mav: Any, send: Callable[[Any], None],
                 announce: Callable[[int, str], None], send_current: Callable[[], None],
                 wall_clock: Callable[[], float], timeout_s: float = 0.25, retries: int = 20,
                 current_seq: Callable[[], int] = lambda: -1,
                 guided: Callable[[MissionItem], MissionResult] | None = None):
        self.nav = nav
        self.mav = mav
        self.send = send
        self.announce = announce
        self.send_current = send_current
        self.wall_clock = wall_clock
        self.timeout_s = timeout_s
        self.retries = retries
        self.current_seq = current_seq
        self.guided = guided
        self.upload: _Upload | None = None
        self.done: _Done | None = None
        self.snapshots: dict[int, list[MissionItem]] = {}
        self.handlers: dict[str, Callable[[Any, tuple[int, int]], None]] = {
            "MISSION_COUNT": self._count, "MISSION_ITEM_INT": self._item_int, "MISSION_ITEM": self._item_float,
            "MISSION_REQUEST_LIST": self._request_list, "MISSION_REQUEST_INT": self._request_int,
            "MISSION_REQUEST": self._request_float, "MISSION_CLEAR_ALL": self._clear_all,
            "MISSION_SET_CURRENT": self._set_current, "MISSION_ACK": self._ack_from_client,
            "MISSION_WRITE_PARTIAL_LIST": self._unsupported, "MISSION_REQUEST_PARTIAL_LIST": self._unsupported,
        }

    @property
    def busy(self) -> bool:
        return self.upload is not None

    def handle(self, name: str, msg: Any, partner: tuple[int, int]) -> None:
        self.handlers[name](msg, partner)

    # ---- sending helpers -----------------------------------------------------------------------------
    def _ack(self, partner: tuple[int, int], result: int, mission_type: int, why: str = "") -> None:
        self.send(self.mav.mission_ack_encode(partner[0], partner[1], result, mission_type))
        if why:
            self.announce(M.MAV_SEVERITY_WARNING if result else M.MAV_SEVERITY_INFO, why)

    def _request(self, up: _Upload) -> None:
        enc = self.mav.mission_request_encode if up.legacy else self.mav.mission_request_int_encode
        self.send(enc(up.partner[0], up.partner[1], up.expected, up.mission_type))
        up.last_request = self.wall_clock()

    # ---- upload --------------------------------------------------------------------------------------
    def _count(self, m: Any, partner: tuple[int, int]) -> None:
        mt = m.mission_type
        if mt not in TYPES:
            self._ack(partner, M.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} not supported")
            return
        up = self.upload
        if up is not None and (up.mission_type != mt or up.partner != partner):
            self._ack(partner, M.MAV_MISSION_DENIED, mt, "mission upload refused: another upload in progress")
            return
        if up is not None and m.count == up.count:
            # the client's timeout resent MISSION_COUNT (our request or its item was lost on the way): go on
            # from the item expected instead of starting over (PX4 does the same before the first item)
            self._request(up)
            return
        self.upload = None
        if m.count == 0:
            self._finish(_Upload(mt, 0, partner))
            return
        if m.count > MAX_ITEMS:
            self._ack(partner, M.MAV_MISSION_NO_SPACE, mt, f"mission of {m.count} items: at most {MAX_ITEMS}")
            return
        self.done = None
        self.upload = _Upload(mt, m.count, partner)
        self._request(self.upload)

    def _item_int(self, m: Any, partner: tuple[int, int]) -> None:
        self._item(item_from_int(m), partner, legacy=False)

    def _item_float(self, m: Any, partner: tuple[int, int]) -> None:
        self._item(item_from_float(m), partner, legacy=True)

    def _item(self, item: MissionItem, partner: tuple[int, int], legacy: bool) -> None:
        if item.current in (2, 3) and item.mission_type == M.MAV_MISSION_TYPE_MISSION:
            self._guided_item(item, partner)
            return
        up = self.upload
        if up is None or up.partner != partner or up.mission_type != item.mission_type:
            d = self.done
            if (up is None and d is not None and d.partner == partner and d.mission_type == item.mission_type
                    and item.seq == d.count - 1):
                self._ack(partner, d.result, d.mission_type)      # the client missed our final ACK
            return
        up.legacy = up.legacy or legacy
        if item.seq != up.expected:
            if item.seq != up.expected - 1:
                self._request(up)
            return
        res = self.nav.validate_item(item)
        if res.code != ACCEPTED:
            self.upload = None
            self._ack(partner, res.code, up.mission_type,
                      f"mission item {item.seq} refused: {res.text or _result_name(res.code)}; old mission kept")
            return
        up.items.append(item)
        up.retries = 0
        if up.expected == up.count:
            self._finish(up)
        else:
            self._request(up)

    def _guided_item(self, item: MissionItem, partner: tuple[int, int]) -> None:
        if self.guided is None:
            self._ack(partner, M.MAV_MISSION_UNSUPPORTED, item.mission_type, "guided mission items not supported")
            return
        res = self.guided(item)
        code = ACCEPTED if res.code == ACCEPTED else M.MAV_MISSION_ERROR
        self._ack(partner, code, item.mission_type,
                  "" if code == ACCEPTED else f"guided target refused: {res.text or _result_name(res.code)}")

    def _finish(self, up: _Upload) -> None:
        self.upload = None
        items = [_renumber(it, i) for i, it in enumerate(up.items)]
        res: MissionResult = self.nav.set_mission(items, up.mission_type)
        why = "" if res.code == ACCEPTED else f"mission refused: {res.text or _result_name(res.code)}"
        self.snapshots.pop(up.mission_type, None)
        self.done = _Done(up.mission_type, up.count, up.partner, res.code)
        self._ack(up.partner, res.code, up.mission_type, why)

    def poll(self) -> None:
        """Network timeouts of an upload in progress (wall clock)."""
        up = self.upload
        if up is None or self.wall_clock() - up.last_request < self.timeout_s:
            return
        if up.retries < self.retries:
            up.retries += 1
            self._request(up)
            return
        self.upload = None
        self._ack(up.partner, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type,
                  f"mission upload timed out waiting for item {up.expected}; old mission kept")

    # ---- download ------------------------------------------------------------------------------------
    def _request_list(self, m: Any, partner: tuple[int, int]) -> None:
        mt = m.mission_type
        if mt not in TYPES:
            self._ack(partner, M.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} not supported")
            return
        items = list(self.nav.mission(mt))
        self.snapshots[mt] = items
        self.send(self.mav.mission_count_encode(partner[0], partner[1], len(items), mt))

    def _lookup(self, seq: int, mt: int, partner: tuple[int, int]) -> MissionItem | None:
        if mt not in TYPES:
            self._ack(partner, M.MAV_MISSION_UNSUPPORTED, mt)
            return None
        items = self.snapshots.get(mt)
        if items is None:
            items = self.snapshots[mt] = list(self.nav.mission(mt))
        if not 0 <= seq < len(items):
            self._ack(partner, M.MAV_MISSION_INVALID_SEQUENCE, mt,
                      f"mission item {seq} requested: the mission has {len(items)} items")
            return None
        return items[seq]

    def _current_flag(self, it: MissionItem) -> int:
        if it.mission_type != M.MAV_MISSION_TYPE_MISSION:
            return 0
        return 1 if it.seq == self.current_seq() else 0

    def _request_int(self, m: Any, partner: tuple[int, int]) -> None:
        it = self._lookup(m.seq, m.mission_type, partner)
        if it is not None:
            self.send(self.mav.mission_item_int_encode(
                partner[0], partner[1], it.seq, it.frame, it.command, self._current_flag(it), it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, it.mission_type))

    def _request_float(self, m: Any, partner: tuple[int, int]) -> None:
        it = self._lookup(m.seq, m.mission_type, partner)
        if it is not None:
            s = _xy_scale(it.frame)
            self.send(self.mav.mission_item_encode(
                partner[0], partner[1], it.seq, it.frame, it.command, self._current_flag(it), it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x / s, it.y / s, it.z, it.mission_type))

    def _unsupported(self, m: Any, partner: tuple[int, int]) -> None:
        self._ack(partner, M.MAV_MISSION_UNSUPPORTED, m.mission_type,
                  f"{m.get_type()} not supported: send the whole mission")

    def _ack_from_client(self, m: Any, partner: tuple[int, int]) -> None:
        self.snapshots.pop(m.mission_type, None)      # download finished (or the client gave up)

    # ---- clear / set current -------------------------------------------------------------------------
    def _clear_all(self, m: Any, partner: tuple[int, int]) -> None:
        mt = m.mission_type
        kinds = TYPES if mt == TYPE_ALL else (mt,) if mt in TYPES else ()
        if not kinds:
            self._ack(partner, M.MAV_MISSION_UNSUPPORTED, mt, f"mission type {mt} not supported")
            return
        if self.upload is not None and self.upload.mission_type in kinds:
            self.upload = None
        result, why = ACCEPTED, ""
        for k in kinds:
            r = self.nav.set_mission([], k)
            self.snapshots.pop(k, None)
            if r.code != ACCEPTED and k == mt:
                result, why = r.code, f"clear refused: {r.text or _result_name(r.code)}"
        self._ack(partner, result, mt, why)

    def _set_current(self, m: Any, partner: tuple[int, int]) -> None:
        r = self.nav.set_current(int(m.seq))
        if r.code != 0:
            self.announce(M.MAV_SEVERITY_WARNING, f"set current item {m.seq} refused: {r.text or r.code}")
        self.send_current()


def _renumber(it: MissionItem, seq: int) -> MissionItem:
    return it if it.seq == seq else MissionItem(**{**it.__dict__, "seq": seq})


def _result_name(code: int) -> str:
    e = M.enums["MAV_MISSION_RESULT"].get(code)
    return e.name if e is not None else f"result {code}"
