"""The interface every mode's rules implement (``ModeRules``), ArduCopter-style: one small module per mode."""

from __future__ import annotations

from ...vehicle_api import Mode
from ..tasks import Task


class ModeRules:
    """A mode's entry rules and what it flies.  ``nav`` is the ``Navigator`` (its state and helpers)."""

    mode: Mode
    armable = True          # may the vehicle arm in this mode

    def refuse(self, nav) -> str:
        """Why the mode cannot be selected now, as the refusal's text ('' = it can)."""
        return ""

    def reenter(self, nav) -> bool:
        """Selecting the mode it is already in starts it again."""
        return False

    def on_ground(self, nav) -> None:
        """Entered armed on the ground (the task queue already cleared)."""

    def tasks(self, nav) -> list[Task]:
        """Entered in flight: what to fly (the queue already cleared)."""
        return [Task("hold")]

    def refill(self, nav) -> list[Task]:
        """The queue ran dry in this mode: more to fly ([] = hold in flight, idle on the ground)."""
        return []
