"""Control allocation (thesis eq. 12, 13, 15): thrust and body moments -> swashplate inputs.

The mixing matrices are the inverses of the control derivatives of the hover model:
  [theta_s0, theta_a0] - trim = M_col^-1 [dT, N],   M_col = [[dT/ds0, dT/da0], [dN/ds0, dN/da0]]
  [theta_lc, theta_ls] - trim = M_cyc^-1 [L, M],    M_cyc = [[dL/dlc, dL/dls], [dM/dlc, dM/dls]]
(T upward thrust in N, L M N body moments in N m, angles in rad).  For the demonstrator, whose cyclic
acts on the lower rotor only, the same derivatives simply come from its own model.

Saturation is handled explicitly and reported, with priorities:
  1. symmetric collective (thrust: keeps the vehicle in the air) inside the per-rotor collective range;
  2. cyclic: when the tilt demand exceeds the +-cyclic limit on either axis, both axes are scaled by the
     same factor so the tilt *direction* is kept;
  3. antisymmetric collective (yaw) gets the collective headroom left by 1.
``Allocation.saturated`` flags each channel; ``achieved`` is what the limited command will produce on the
linear model.  ``Allocator.allocate`` is the readable (numpy) form; the controllers run the same arithmetic
compiled (``kernels.allocate`` over ``Allocator.consts``), and the tests check that the two agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..hover_model import HoverModel

CHANNELS = ("thrust", "roll", "pitch", "yaw")


@dataclass
class Allocation:
    u: np.ndarray          # [theta_s0, theta_lc, theta_ls, theta_a0] (rad), within limits
    demand: np.ndarray     # [dT (N), L, M, N (N m)] asked for
    achieved: np.ndarray   # what u delivers on the linear model
    saturated: np.ndarray  # bool per channel (thrust, roll, pitch, yaw)

    @property
    def any_saturated(self) -> bool:
        return bool(self.saturated.any())


class Allocator:
    def __init__(self, model: HoverModel):
        D = model.force_moment_derivatives()  # rows T, L, M, N; columns s0, lc, ls, a0
        self.model = model
        self.M_col = np.array([[D[0, 0], D[0, 3]], [D[3, 0], D[3, 3]]])
        self.M_cyc = np.array([[D[1, 1], D[1, 2]], [D[2, 1], D[2, 2]]])
        self.M_col_inv = np.linalg.inv(self.M_col)
        self.M_cyc_inv = np.linalg.inv(self.M_cyc)
        self.D = D
        self.u_trim = model.u_trim.copy()
        self.cmin, self.cmax = model.collective_limits
        self.cyc = model.cyclic_limit
        # margin so that the plant's own clipping never acts: the allocator is the one that limits
        self.eps = 1e-9
        self.consts = self._pack()

    def _pack(self) -> np.ndarray:
        """The allocation as the constants vector of the compiled kernel (``kernels.allocate``, ``A_*``)."""
        from . import kernels as k

        a = np.zeros(k.NA)
        a[k.A_MCOL:k.A_MCOL + 4] = self.M_col_inv.ravel()
        a[k.A_MCYC:k.A_MCYC + 4] = self.M_cyc_inv.ravel()
        a[k.A_TRIM:k.A_TRIM + 4] = self.u_trim
        a[k.A_D:k.A_D + 16] = self.D.ravel()
        a[k.A_CMIN], a[k.A_CMAX], a[k.A_CYC], a[k.A_EPS] = self.cmin, self.cmax, self.cyc, self.eps
        return a

    def allocate(self, dT: float, L: float, M: float, N: float) -> Allocation:
        """Map a thrust increment over hover trim dT (N, up) and body moments (N m) to the four inputs."""
        demand = np.array([dT, L, M, N], dtype=float)
        sat = np.zeros(4, dtype=bool)
        s0a0 = self.M_col_inv @ np.array([dT, N]) + self.u_trim[[0, 3]]
        lcls = self.M_cyc_inv @ np.array([L, M]) + self.u_trim[[1, 2]]
        s0, a0 = float(s0a0[0]), float(s0a0[1])
        lo, hi = self.cmin + self.eps, self.cmax - self.eps
        if s0 < lo or s0 > hi:
            sat[0] = True
            s0 = min(max(s0, lo), hi)
        room = min(hi - s0, s0 - lo)
        if abs(a0) > room:
            sat[3] = True
            a0 = float(np.sign(a0)) * room
        lim = self.cyc - self.eps
        peak = float(np.max(np.abs(lcls)))
        if peak > lim:
            lcls = lcls * (lim / peak)
            sat[1] = sat[2] = True
        u = np.array([s0, lcls[0], lcls[1], a0])
        achieved = self.D @ (u - self.u_trim)
        return Allocation(u=u, demand=demand, achieved=achieved, saturated=sat)
