"""The autopilot ships the hover models it was tuned on; they must match what the plant gives today."""

import json
import math

import numpy as np
import pytest
from scipy.signal import StateSpace, lsim

from autopilot.hover_model import HoverModel, shipped_path
from sitl import params
from sitl.analysis.linearize import linearize
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant


@pytest.mark.parametrize("flapping", [False, True], ids=["9-state", "13-state"])
@pytest.mark.parametrize("vehicle", ["ingenuity", "demonstrator"])
def test_shipped_hover_model_matches_the_plant(vehicle, flapping):
    v, e = params.load(vehicle)
    fresh = linearize(v, e, flapping=flapping)
    path = shipped_path(vehicle, flapping)
    shipped = json.loads(path.read_text())
    assert shipped["states"] == fresh.states
    for key in ("M", "F", "G"):
        a, b = np.array(shipped[key]), getattr(fresh, key)
        scale = np.abs(b).max()
        assert np.allclose(a, b, rtol=1e-6, atol=1e-9 * scale), (
            f"{vehicle}: shipped {key} differs from the plant's linearisation; regenerate with "
            f"python -m sitl.analysis linearize --vehicle {vehicle} {'--flapping ' if flapping else ''}"
            f"--out autopilot/data/{path.name}")
    hm = HoverModel.load(vehicle, flapping=flapping)
    assert len(hm.states) == (13 if flapping else 9)
    assert hm.mass == v.mass and hm.gravity == e.gravity
    assert np.allclose(hm.inertia, [v.inertia_xx, v.inertia_yy, v.inertia_zz])


def test_autopilot_never_imports_the_simulator():
    import pathlib
    import re

    root = pathlib.Path(__file__).resolve().parents[1] / "autopilot"
    for f in root.rglob("*.py"):
        assert not re.search(r"^\s*(from|import)\s+sitl\b", f.read_text(), re.M), f


def _rate_step(model: HoverModel, t, step, servo_bw):
    """Roll rate of the linear model (with the servo lag) after a theta_lc step at t = 0."""
    n = model.A.shape[0]
    A = np.zeros((n + 1, n + 1))
    A[:n, :n], A[:n, n], A[n, n] = model.A, model.B[:, 1], -servo_bw
    B = np.zeros((n + 1, 1))
    B[n, 0] = servo_bw
    _, y, _ = lsim(StateSpace(A, B, np.eye(n + 1), np.zeros((n + 1, 1))), np.full(t.size, step), t)
    return y[:, model.idx("p")]


def test_design_model_matches_the_plant_and_the_quasi_steady_one_does_not():
    """Why the loops are shaped on the 13-state model: a 0.2 deg lateral-cyclic step on the nonlinear plant
    (servo lag and flapping dynamic) against both shipped models with the same servo lag."""
    v, e = params.load()
    plant, tr = Plant(v, e), trim_hover(v, e)
    step, dt = math.radians(0.2), 1e-3
    t = np.arange(501) * dt
    x = plant.hover_state(50.0, tr)
    u = tr.u.copy()
    u[1] += step
    p = [x[10]]
    for k in range(500):
        x = plant.step(x, u, t[k], dt)
        p.append(x[10])
    p = np.asarray(p)
    p13 = _rate_step(HoverModel.load(flapping=True), t, step, v.servo_bandwidth)
    p9 = _rate_step(HoverModel.load(), t, step, v.servo_bandwidth)
    late = t >= 0.1
    err13 = np.max(np.abs(p13[late] - p[late]) / np.abs(p[late]))
    err9 = np.min(np.abs(p9[late] - p[late]) / np.abs(p[late]))
    assert err13 < 0.01, err13   # measured 0.5 %
    assert err9 > 0.25, err9     # measured 29-56 %: the quasi-steady model is ~1.5x too responsive
