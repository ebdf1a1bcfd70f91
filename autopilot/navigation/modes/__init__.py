"""Each mode's rules in one small module (ArduCopter-style: mode_auto.cpp, mode_guided.cpp, ...), behind
``ModeRules`` (``base``): entry checks, what entering it flies, what it flies when the queue runs dry.
``RULES[mode]`` is what the navigator delegates to."""

from __future__ import annotations

from ...vehicle_api import Mode
from .auto import AutoMode
from .base import ModeRules
from .brake import BrakeMode
from .guided import GuidedMode
from .land import LandMode
from .loiter import LoiterMode
from .rtl import RtlMode
from .stabilize import StabilizeMode

RULES: dict[Mode, ModeRules] = {r.mode: r for r in (StabilizeMode(), AutoMode(), GuidedMode(), LoiterMode(),
                                                     RtlMode(), LandMode(), BrakeMode())}

__all__ = ["RULES", "ModeRules"]
