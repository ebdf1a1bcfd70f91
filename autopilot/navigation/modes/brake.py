"""BRAKE: a hard stop at BRAKE_ACCEL, then hold; not armable."""

from __future__ import annotations

from ...vehicle_api import Mode
from ..tasks import Task
from .base import ModeRules


class BrakeMode(ModeRules):
    mode = Mode.BRAKE
    armable = False

    def tasks(self, nav) -> list[Task]:
        return [Task("hold", accel=nav.params.brake_accel)]
