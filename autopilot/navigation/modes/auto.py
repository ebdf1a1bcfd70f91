"""AUTO: fly the stored mission.  The executor (``executor.MissionExecutor``) says which item is next and
runs the DO items; this module turns each navigation item into tasks (``nav_tasks``).  Refused without a
navigation item; selected again while not running (armed) it starts again; armed in AUTO it starts."""

from __future__ import annotations

import math

from ...vehicle_api import MissionItem, Mode
from .. import mission as M
from ..tasks import Task
from .base import ModeRules
from .rtl import rtl_tasks


def start_auto(nav, restart: bool = False) -> None:
    nav.tasks.clear()
    nav.ex.start(restart)
    nav.speed = nav.params.wp_speed


def next_item_tasks(nav) -> list[Task]:
    for _ in range(len(nav.ex.items) + 1):
        it = nav.ex.next_nav_item(nav._set_speed, nav._reached)
        if it is None:
            return []
        tasks = nav_tasks(nav, it)
        if tasks:
            return tasks
        nav.ex.item_done()       # nothing to fly (e.g. a landing item while on the ground)
    return []


def nav_tasks(nav, it: MissionItem) -> list[Task]:
    """The tasks that fly one navigation item (``[]``: nothing to fly, reported reached where due)."""
    P = nav.params
    cmd, seq = it.command, it.seq
    here = (nav.ref_p[0], nav.ref_p[1])
    if cmd == M.NAV_RETURN_TO_LAUNCH:
        if not nav.flying:
            nav._reached(seq)
            return []
        return rtl_tasks(nav, seq)
    if cmd == M.NAV_LAND:
        if not nav.flying:
            nav._reached(seq)
            return []
        tasks = []
        if it.frame == M.LOCAL_NED or it.x != 0 or it.y != 0:
            n, e, _ = M.item_position(it, nav.home, here)
            tasks.append(Task("goto", (n, e, nav.ref_p[2]), radius=P.wp_radius))
        return tasks + [Task("land", seq=seq)]
    if cmd == M.NAV_DELAY:        # hold where it is for p1 s (on the ground: nothing to wait for)
        if not nav.flying or it.param1 <= 0:
            nav._reached(seq)
            return []
        return [Task("hold", duration=float(it.param1), seq=seq)]
    h = M.item_height(it, nav.home)
    if cmd == M.NAV_TAKEOFF:
        tgt = (here[0], here[1], -h)
        if not nav.flying:
            return [Task("takeoff", tgt, seq=seq)]
        return [Task("goto", tgt, radius=P.wp_radius, seq=seq)]
    n, e, d = M.item_position(it, nav.home, here)
    tasks = []
    if not nav.flying:       # no NAV_TAKEOFF first: take off to this waypoint's height, then go
        tasks.append(Task("takeoff", (here[0], here[1], d)))
    yaw = math.radians(it.param4) if math.isfinite(it.param4) and cmd == M.NAV_WAYPOINT else None
    radius = it.param2 if cmd == M.NAV_WAYPOINT and math.isfinite(it.param2) and it.param2 > 0 \
        else P.wp_radius
    tasks.append(Task("goto", (n, e, d), yaw=yaw, radius=radius, seq=seq))
    hold = it.param1 if math.isfinite(it.param1) and it.param1 > 0 else 0.0
    if hold > 0:
        tasks.append(Task("hold", duration=hold))
    return tasks


class AutoMode(ModeRules):
    mode = Mode.AUTO

    def refuse(self, nav) -> str:
        r = nav.ex.flyable()
        return f"Mode AUTO: {r}" if r else ""

    def reenter(self, nav) -> bool:
        return not nav.ex.running and nav.armed

    def on_ground(self, nav) -> None:
        start_auto(nav)

    def tasks(self, nav) -> list[Task]:
        start_auto(nav)
        return []

    def refill(self, nav) -> list[Task]:
        if not nav.ex.running:
            return []
        nav.ex.item_done()
        return next_item_tasks(nav)
