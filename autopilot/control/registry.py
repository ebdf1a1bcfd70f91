"""Controllers by name: ``make_controller("baseline" | "nonlinear", model, gains)``.

Construction by name lives here, beside the implementations, and not in ``base.py``: the interface module
imports no implementation, so ``base -> baseline/nonlinear/reference -> base`` is no circle
(tests/test_import_graph.py holds it so).
"""

from __future__ import annotations

from ..hover_model import HoverModel
from .base import Controller, ControllerError
from .baseline import BaselineController
from .nonlinear import NonlinearController

_CONTROLLERS = {"baseline": BaselineController, "nonlinear": NonlinearController}


def controller_names() -> tuple[str, ...]:
    return tuple(_CONTROLLERS)


def make_controller(name: str, model: HoverModel, gains=None) -> Controller:
    cls = _CONTROLLERS.get(name)
    if cls is None:
        raise ControllerError(f"unknown controller {name!r}: choose one of {', '.join(controller_names())}")
    return cls(model, gains)


__all__ = ["controller_names", "make_controller"]
