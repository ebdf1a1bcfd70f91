"""The mission executor's bookkeeping: the stored missions (mission, fence, rally), the current item, DO_JUMP
counters, MISSION_STATE, and stepping through DO items.  What a navigation item flies is the navigator's
(``modes.auto.nav_tasks``); this class says which item is next and reports progress as events
(``mission_current`` whenever the current item changes, ``item_reached`` through the navigator's callback).

DO items run when reached in the sequence: DO_CHANGE_SPEED sets the cruise speed from the next leg on
(p2 m/s, at most NAV_VEL_MAX_XY; NaN or -1 no change), DO_JUMP jumps to p1 p2 times (-1 forever; counters reset when the mission
restarts or the current item is set).  Each DO item reports ``item_reached`` when passed (a DO_JUMP once its
repeats are used up), so a mission ending in a DO item still reports its last item.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from ..vehicle_api import Event, MissionItem, MissionResult
from . import mission as M

MS_NONE, MS_NOT_STARTED, MS_ACTIVE, MS_PAUSED, MS_COMPLETE = 1, 2, 3, 4, 5   # MISSION_STATE


class MissionExecutor:
    def __init__(self, home, params, emit: Callable[[Event], None]):
        self.home, self.params = home, params
        self._emit = emit
        self.items: list[MissionItem] = []
        self.fence_items: list[MissionItem] = []
        self.rally_items: list[MissionItem] = []
        self.fence = M.Fence([], home)
        self.seq = 0
        self.state = MS_NONE
        self.running = False                 # AUTO is flying the mission
        self.item_active: int | None = None  # the navigation item being flown
        self._jump_left: dict[int, int] = {}

    # ---- storage
    def store(self, items: list[MissionItem], mission_type: int) -> MissionResult:
        """Validate the whole list and replace the stored one of that type only if all of it is good."""
        items = list(items)
        if mission_type not in (0, 1, 2):
            return MissionResult(M.INVALID, f"mission type {mission_type} unknown")
        for it in items:
            if it.mission_type != mission_type:
                return MissionResult(M.INVALID, f"item {it.seq} is of mission type {it.mission_type}, "
                                                f"not {mission_type}")
        r = M.validate_list(items, self.home, self.params)
        if r.code == M.ACCEPTED and mission_type == 1:
            r = M.check_fence_list(items)
        if r.code != M.ACCEPTED:
            return r
        if mission_type == 1:
            self.fence_items = items
            self.fence = M.Fence(items, self.home)
        elif mission_type == 2:
            self.rally_items = items
        else:
            self.items = items
            self.item_active = None
            self.restart_at(self.first_seq() if items else 0)
            self.state = MS_NOT_STARTED if items else MS_NONE
        return MissionResult(M.ACCEPTED)

    def stored(self, mission_type: int) -> list[MissionItem]:
        return list({0: self.items, 1: self.fence_items, 2: self.rally_items}.get(mission_type, []))

    # ---- position in the mission
    def first_seq(self) -> int:
        return 1 if self.items and M.is_home_item(self.items[0], self.home, self.params) else 0

    def set_seq(self, seq: int) -> None:
        if seq != self.seq:
            self.seq = seq
            if 0 <= seq < len(self.items):
                self._emit(Event("mission_current", seq=seq))

    def restart_at(self, seq: int) -> None:
        """Current item = ``seq`` (announced even if unchanged), DO_JUMP counters reset."""
        self._jump_left.clear()
        self.seq = -1
        self.set_seq(seq)

    def flyable(self) -> str:
        """'' if the mission has something to fly, else why not."""
        if not any(it.command in M.NAV_COMMANDS for it in self.items[self.first_seq():]):
            return "no mission" if not self.items else "mission has no navigation item"
        return ""

    # ---- running
    def start(self, restart: bool = False) -> None:
        if restart or self.state == MS_COMPLETE or self.seq >= len(self.items):
            self.restart_at(self.first_seq())
        self.item_active = None
        self.running = True
        self.state = MS_ACTIVE

    def pause(self) -> None:
        """Leaving AUTO: the interrupted item is flown again on resume."""
        if self.running:
            self.running = False
            self.state = MS_PAUSED
            if self.item_active is not None:
                self.seq = self.item_active
                self.item_active = None

    def item_done(self) -> None:
        if self.item_active is not None:
            self.item_active = None
            self.set_seq(self.seq + 1)

    def _complete(self) -> None:
        self.running = False
        self.state = MS_COMPLETE
        self._emit(Event("statustext", severity=6, text="Mission complete"))

    def disarmed(self) -> None:
        """Touchdown (or disarm) while running: the landing item is done; the mission is complete or paused."""
        if not self.running:
            return
        nxt = self.seq + 1 if self.item_active is not None else self.seq
        self.item_active = None
        if nxt >= len(self.items):
            self.seq = len(self.items) - 1
            self._complete()
        else:
            self.running = False
            self.set_seq(nxt)
            self.state = MS_PAUSED

    def next_nav_item(self, on_speed: Callable[[float], None], on_reached: Callable[[int], None]):
        """Run DO items from the current one on; return the next navigation item (now active), or None when the
        mission is complete (or a DO_JUMP loop holds no navigation item)."""
        n = len(self.items)
        for _ in range(2 * n + 2):
            if self.seq >= n:
                self._complete()
                return None
            it = self.items[self.seq]
            if self.seq == 0 and M.is_home_item(it, self.home, self.params):
                self.set_seq(1)
                continue
            if it.command == M.DO_CHANGE_SPEED:
                if math.isfinite(it.param2) and it.param2 > 0:
                    on_speed(float(it.param2))
                on_reached(self.seq)
                self.set_seq(self.seq + 1)
                continue
            if it.command == M.DO_JUMP:
                left = self._jump_left.get(self.seq, int(it.param2))
                if left != 0:
                    self._jump_left[self.seq] = left - 1 if left > 0 else -1
                    self.set_seq(int(it.param1))
                    continue
                on_reached(self.seq)
                self.set_seq(self.seq + 1)
                continue
            self.item_active = self.seq
            return it
        self._emit(Event("statustext", severity=4, text="Mission: DO_JUMP loop without a navigation item, stopping"))
        self._complete()
        return None
