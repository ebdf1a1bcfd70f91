"""Battery energy model: electrical power from the commanded thrust, a Li-ion pack's voltage curve.

Power (W): disarmed ``p_avionics`` (rotors stopped, for the energy budget); armed at minimum collective
``p_idle`` (rotor profile power at speed); flying ``p_idle + (p_hover - p_idle) (T / T_hover)^1.5``, the
induced part growing with thrust^1.5 (momentum theory), so that hover draws ``p_hover`` (~350 W, data).
The thrust is estimated from the commanded collective with the hover model's thrust derivative.
Pack: ``cells`` Li-ion cells in series, open-circuit voltage per cell from the state of charge (a typical
NMC 18650 discharge curve, 4.2 V full, 3.0 V empty), internal resistance ``r_int``; the current solves
P = (V_oc - I R) I.  Charge is counted in the usable flight capacity (mAh).
"""

from __future__ import annotations

import bisect
import math

# open-circuit voltage per cell (V) vs state of charge (0..1): typical Li-ion NMC curve
_SOC = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.0)
_OCV = (3.00, 3.30, 3.45, 3.58, 3.65, 3.70, 3.75, 3.82, 3.90, 3.98, 4.08, 4.20)


def cell_ocv(soc: float) -> float:
    """Piecewise-linear in the table (``numpy.interp``'s result; bisect on a 12-entry tuple is ~10x cheaper
    per scalar call, and this runs every control step)."""
    if soc <= 0.0:
        return _OCV[0]
    if soc >= 1.0:
        return _OCV[-1]
    i = bisect.bisect_right(_SOC, soc) - 1
    f = (soc - _SOC[i]) / (_SOC[i + 1] - _SOC[i])
    return _OCV[i] + f * (_OCV[i + 1] - _OCV[i])


class Battery:
    def __init__(self, params):
        self.consumed_mah = 0.0
        self.consumed_wh = 0.0
        self.current_a = 0.0
        self.power_w = 0.0
        self.set_params(params)
        self.voltage_v = self._ocv()

    def set_params(self, params) -> None:
        self.p = params
        self.capacity_mah = params.batt_capacity
        self.cells = int(params.batt_cells)

    def _ocv(self) -> float:
        return self.cells * cell_ocv(self.soc())

    def soc(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    def remaining_pct(self) -> float:
        return 100.0 * self.soc()

    def power(self, armed: bool, thrust_frac: float | None) -> float:
        p = self.p
        if not armed:
            return p.batt_p_avionics
        if thrust_frac is None:
            return p.batt_p_idle
        tf = max(0.0, thrust_frac)
        return p.batt_p_idle + (p.batt_p_hover - p.batt_p_idle) * tf ** 1.5

    def step(self, dt: float, power_w: float) -> None:
        """Draw ``power_w`` for ``dt`` s."""
        if dt <= 0.0:
            return
        voc = self._ocv()
        r = self.p.batt_r_int
        disc = voc * voc - 4.0 * r * power_w
        if r <= 0.0:
            i = power_w / voc
        elif disc <= 0.0:                 # the pack cannot deliver this power: maximum-power point
            i = voc / (2.0 * r)
        else:
            i = (voc - math.sqrt(disc)) / (2.0 * r)
        self.current_a = i
        self.voltage_v = voc - i * r
        self.power_w = power_w
        self.consumed_mah += i * dt / 3.6
        self.consumed_wh += self.voltage_v * i * dt / 3600.0
