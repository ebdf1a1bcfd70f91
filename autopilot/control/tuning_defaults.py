"""Default gains of each vehicle: the tuning of ``design/tuning.py`` applied to the shipped hover models.

The loops are shaped on the 13-state design model (``<vehicle>_hover_flapping.json``, which matches the
plant) with the allocation of the 9-state controller model (``<vehicle>_hover.json``); see
``design/tuning.py`` for why.  Computed once per process (deterministic: the same model files give the
same gains); the model files and the specs in ``tuning.py`` are the data the gains come from.
"""

from __future__ import annotations

from functools import cache

from ..hover_model import HoverModel
from .gains import BaselineGains, NonlinearGains


@cache
def baseline_gains(vehicle: str = "ingenuity") -> BaselineGains:
    from .design.tuning import tune_baseline

    return tune_baseline(HoverModel.load(vehicle), design=HoverModel.load(vehicle, flapping=True))


def default_gains(controller: str, vehicle: str = "ingenuity"):
    """The tuned gains of a controller (by name) for a vehicle."""
    return baseline_gains(vehicle) if controller == "baseline" else nonlinear_gains(vehicle)


@cache
def nonlinear_gains(vehicle: str = "ingenuity") -> NonlinearGains:
    from .design.tuning import tune_nonlinear

    return tune_nonlinear(HoverModel.load(vehicle), design=HoverModel.load(vehicle, flapping=True))
