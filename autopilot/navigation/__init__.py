"""The vehicle's navigator: modes, mission executor, takeoff/landing phases, failsafes, battery model."""

from .navigator import Navigator
from .params import FsAction, NavParamError, NavParams

__all__ = ["FsAction", "NavParamError", "NavParams", "Navigator"]
