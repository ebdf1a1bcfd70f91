"""Baseline controller: the Ingenuity-style cascade of thesis Fig. 4 (Grip et al. 2018).

* heave: PID on altitude -> vertical acceleration demand -> thrust increment m * a (no tilt
  compensation: the baseline is a linear design about hover);
* yaw: PID on heading (wrapped) with the derivative on the measured yaw rate;
* roll, pitch: PD on the Euler angles with the derivative on the measured body rates;
* horizontal position: PID in the local ground frame (NED) producing horizontal acceleration demands,
  rotated by the yaw angle into the heading frame and turned into roll/pitch references
  (theta_ref = -a_x / g, phi_ref = a_y / g, small-angle), limited to ``max_tilt``.
Mixing through the allocation of eq. 12-13.  Anti-windup: an integrator whose channel saturated in the
allocation keeps the value it had before the step (conditional integration), on top of each PID's own
output limits and back-calculation; the outer integrators also integrate only inside an error band
around the setpoint (``band_*`` of the gains), so that a step's transient is not stored in them.

The per-step arithmetic runs compiled (``kernels.baseline_step``); ``reference.ReferenceBaseline`` is the
same law in plain Python, the specification the tests hold the kernel to.
"""

from __future__ import annotations

import numpy as np

from ..hover_model import HoverModel
from . import kernels as k
from .allocation import Allocator
from .base import Command, Controller, ControllerError, Setpoint, VehicleState
from .gains import BaselineGains


class BaselineController(Controller):
    name = "baseline"

    def __init__(self, model: HoverModel, gains: BaselineGains | None = None):
        super().__init__(model)
        if gains is None:
            from .tuning_defaults import baseline_gains

            gains = baseline_gains(model.vehicle)
        self.alloc = Allocator(model)
        self._A = self.alloc.consts
        self._info = np.zeros(k.NBLI)
        self.gains = gains

    @property
    def gains(self) -> BaselineGains:
        return self._gains

    @gains.setter
    def gains(self, g: BaselineGains) -> None:
        """Set the gains (packs the kernel's arrays) and reset the controller's state."""
        for name, on_measurement in (("horizontal", False), ("heave", False), ("yaw", True), ("roll", True),
                                     ("pitch", True)):
            if getattr(g, name).derivative_on_measurement != on_measurement:
                where = "the measured rate" if on_measurement else "the error rate"
                raise ControllerError(f"baseline {name} loop: its derivative acts on {where}")
        m = self.model
        c = np.zeros(k.NBL)
        c[k.BL_MASS], c[k.BL_GRAV] = m.mass, m.gravity
        c[k.BL_IX], c[k.BL_IY], c[k.BL_IZ] = np.asarray(m.inertia, dtype=float)
        c[k.BL_TMAX] = g.max_tilt
        c[k.BL_BAND_H], c[k.BL_BAND_Z], c[k.BL_BAND_Y] = g.band_horizontal, g.band_heave, g.band_yaw
        self._gains = g
        self._C = c
        self._G = k.pid_rows([g.horizontal, g.horizontal, g.heave, g.yaw, g.roll, g.pitch])
        self._S = np.zeros((6, k.NS))

    def reset(self) -> None:
        self._S.fill(0.0)

    def step(self, state: VehicleState, sp: Setpoint, dt: float) -> Command:
        u = np.empty(4)
        sat = np.empty(4, dtype=np.bool_)
        if k.baseline_step(state.position, state.velocity, state.quaternion, state.rates, sp.position,
                           sp.velocity, sp.acceleration, float(sp.yaw), float(dt), self._C, self._A, self._G, self._S,
                           u, sat, self._info):
            raise ControllerError(f"baseline controller: non-finite state or setpoint, or bad dt ({dt!r})")
        return Command(u, sat, {})        # (positional, the info dict given: the fastest construction)

    def last_info(self) -> dict:
        i = self._info.copy()
        return {"phi_ref": float(i[k.BLI_PHI_REF]), "theta_ref": float(i[k.BLI_THETA_REF]),
                "accel_ref_ne": (float(i[k.BLI_ACC_NE]), float(i[k.BLI_ACC_NE + 1])),
                "demand": i[k.BLI_DEMAND:k.BLI_DEMAND + 4], "achieved": i[k.BLI_ACHIEVED:k.BLI_ACHIEVED + 4]}
