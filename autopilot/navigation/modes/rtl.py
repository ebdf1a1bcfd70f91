"""RTL: climb to RTL_ALT (at most NAV_ALT_MAX) if lower, fly home at RTL_SPEED (0: WPNAV_SPEED), land; on the ground it disarms."""

from __future__ import annotations

from ...vehicle_api import Mode
from ..tasks import Task
from .base import ModeRules


def rtl_tasks(nav, seq: int = -1) -> list[Task]:
    """The return: climb (if below RTL_ALT), home at that height, land (reporting ``seq`` on touchdown)."""
    P = nav.params
    z = nav.ref_p[2]
    tasks = []
    rtl_alt = min(P.rtl_alt, P.alt_max)      # never above the vehicle's ceiling
    if rtl_alt > 0 and -z < rtl_alt:
        z = -rtl_alt
        tasks.append(Task("goto", (nav.ref_p[0], nav.ref_p[1], z), radius=max(P.wp_radius, 1.0)))
    tasks.append(Task("goto", (0.0, 0.0, z), radius=P.wp_radius))
    tasks.append(Task("land", seq=seq))
    return tasks


class RtlMode(ModeRules):
    mode = Mode.RTL
    armable = False

    def on_ground(self, nav) -> None:
        nav._do_disarm("Disarming: landed")

    def tasks(self, nav) -> list[Task]:
        nav.speed = nav.params.rtl_speed or nav.params.wp_speed
        return rtl_tasks(nav)
