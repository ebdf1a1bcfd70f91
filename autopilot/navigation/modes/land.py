"""LAND: land where it is (descent, final phase, touchdown, disarm); selected on the ground it disarms."""

from __future__ import annotations

from ...vehicle_api import Mode
from ..tasks import Task
from .base import ModeRules


class LandMode(ModeRules):
    mode = Mode.LAND
    armable = False

    def on_ground(self, nav) -> None:
        nav._do_disarm("Disarming: landed")

    def tasks(self, nav) -> list[Task]:
        return [Task("land")]
