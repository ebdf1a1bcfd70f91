"""Margins of both controllers' loops (the report behind ``python -m autopilot.control.design margins``)."""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np

from ...hover_model import HoverModel
from ..tuning_defaults import default_gains
from .loops import BREAKS, closed_loop_poles, loop_transfer, mimo_input_loop, plant_system
from .margins import bode_data, json_safe, loop_margins, multiloop_disk_margins, nichols_plot

OMEGA = np.logspace(-3, np.log10(2500.0), 500)
KEYS = ("crossover_rad_s", "gain_margin_db", "phase_margin_deg", "disk_gain_margin_db", "disk_phase_margin_deg")


def gain_margins(L, omega) -> tuple[float, float]:
    """(upward, downward) gain margins in dB from every -180 deg (mod 360) phase crossing of L(jw).

    Loops around the open-loop-unstable hover modes and integrators are conditionally stable: they also
    go unstable if their gain *drops* (the crossings below 0 dB frequency, where |L| > 1).  The classical
    gain margin is the smaller of the two; inf when there is no such crossing."""
    mag, phase = bode_data(L, omega)
    ph = np.degrees(phase) + 180.0
    k = np.floor(ph / 360.0 + 0.5)  # nearest multiple of 360 deg
    rel = ph - 360.0 * k
    up, down = math.inf, math.inf
    for i in np.nonzero((np.sign(rel[:-1]) != np.sign(rel[1:])) & (k[:-1] == k[1:]))[0]:
        f = rel[i] / (rel[i] - rel[i + 1])
        g = math.exp((1 - f) * math.log(mag[i]) + f * math.log(mag[i + 1]))
        db = 20 * math.log10(g)
        if db < 0:
            up = min(up, -db)
        else:
            down = min(down, db)
    return up, down


def gains_for(model: HoverModel, controller: str):
    return default_gains(controller, model.vehicle)


def margins_report(model: HoverModel, controller: str, gains=None, plot_dir=None,
                   analysed: HoverModel | None = None) -> dict:
    """Margins of every loop; ``analysed`` is the plant model (default: the design model)."""
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        # python-control's polynomial margin search overflows on these high-order loops; the margins
        # used here come from frequency responses
        warnings.simplefilter("ignore", RuntimeWarning)
        return _margins_report(model, controller, gains, plot_dir, analysed)


def loop_report(model: HoverModel, controller: str, loop: str, gains=None,
                analysed: HoverModel | None = None) -> dict:
    """One loop's entry of ``margins_report`` (``report["loops"][loop]``, the same numbers) without the rest:
    the multiloop disk margin, which costs most of the report, is not computed."""
    gains = gains_for(model, controller) if gains is None else gains
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        entry, _ = _loop_entry(model, controller, gains, loop, plant_system(analysed or model))
    return json_safe(entry)


def _loop_entry(model, controller, gains, name, plant) -> tuple[dict, object]:
    """(margins of the loop broken at ``name``, every other loop closed; its loop transfer)."""
    L = loop_transfer(model, controller, gains, name, plant=plant)
    m = loop_margins(L, OMEGA)
    entry = {k: m[k] for k in KEYS}
    entry["closed_loop_stable"] = m["closed_loop_stable"]
    up, down = gain_margins(L, OMEGA)
    entry["gain_margin_upper_db"] = up
    entry["gain_margin_lower_db"] = down
    entry["gain_margin_db"] = min(up, down) if m["closed_loop_stable"] else 0.0
    return entry, L


def _margins_report(model, controller, gains, plot_dir, analysed) -> dict:
    gains = gains_for(model, controller) if gains is None else gains
    pm = analysed or model
    plant = plant_system(pm)
    loops = {}
    Ls = {}
    for name in BREAKS:
        loops[name], Ls[name] = _loop_entry(model, controller, gains, name, plant)
    Lm = mimo_input_loop(model, controller, gains, plant=plant)
    mm = multiloop_disk_margins(Lm, OMEGA)
    poles = closed_loop_poles(model, controller, gains, plant=plant)
    rep = {
        "controller": controller,
        "vehicle": model.vehicle,
        "plant_states": len(pm.states) + 3,
        "loops": loops,
        "multiloop": {"disk_gain_margin_db": mm["disk_gain_margin_db"],
                      "disk_phase_margin_deg": mm["disk_phase_margin_deg"],
                      "disk_margin": mm["disk_margin"]},
        "closed_loop_stable": bool(np.all(poles.real < 0)),
        "max_closed_loop_pole_real": float(np.max(poles.real)),
        "crossover_design_rad_s": dict(gains.crossover),
    }
    if plot_dir:
        path = Path(plot_dir) / f"nichols_{controller}.png"
        nichols_plot(Ls, path, OMEGA, title=f"{controller} controller, loops broken one at a time")
        rep["plot"] = str(path)
    return json_safe(rep)
