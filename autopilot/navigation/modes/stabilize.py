"""STABILIZE: listed so a GCS's mode list is complete, never flown (no pilot): always refused."""

from __future__ import annotations

from ...vehicle_api import Mode
from .base import ModeRules


class StabilizeMode(ModeRules):
    mode = Mode.STABILIZE
    armable = False

    def refuse(self, nav) -> str:
        return "Mode STABILIZE needs a pilot: not available"
