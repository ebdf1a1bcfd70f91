"""LOITER: stop and hold where it is (the boot mode: PX4 HOLD, harmless on the ground)."""

from __future__ import annotations

from ...vehicle_api import Mode
from .base import ModeRules


class LoiterMode(ModeRules):
    mode = Mode.LOITER
