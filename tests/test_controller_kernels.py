"""The compiled controllers (numba kernels) give the commands of the pure-Python reference (``reference.py``).

Same Command.u to 1e-12 and the same saturation flags, over random states and setpoints (large errors, so
that the tilt limit, the allocation's saturations and the integrator holds all act, and resets in between)
and over whole flights on the nonlinear plant, with the reference shadowing the compiled controller step by
step.  Also: the allocation kernel against ``Allocator.allocate``, bad input, the lazy ``last_info``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot.control import kernels as k
from autopilot.control.allocation import Allocator
from autopilot.control.base import ControllerError, Setpoint, VehicleState
from autopilot.control.gains import override_gains
from autopilot.control.nonlinear import NonlinearController
from autopilot.control.reference import ReferenceBaseline, ReferenceNonlinear
from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.hover_model import HoverModel
from sitl import params
from sitl.analysis.trim import trim_hover
from sitl.plant import Plant, quat_to_dcm
from sitl.scenarios import build

TOL = 1e-12
DT = 0.002
REFERENCE = {"nonlinear": ReferenceNonlinear, "baseline": ReferenceBaseline}


def _random_state(rng) -> VehicleState:
    q = rng.normal(size=4)
    if rng.random() < 0.7:   # mostly modest tilts, some arbitrary attitudes
        q = np.array([1.0, *(0.15 * rng.normal(size=2)), rng.normal()])
    q /= np.linalg.norm(q)
    return VehicleState(position=rng.normal(scale=2.0, size=3), velocity=rng.normal(scale=1.0, size=3),
                        quaternion=q, rates=rng.normal(scale=0.5, size=3))


def _random_setpoint(rng) -> Setpoint:
    return Setpoint(position=rng.normal(scale=3.0, size=3), yaw=float(rng.uniform(-4, 4)),
                    velocity=rng.normal(scale=0.5, size=3), acceleration=rng.normal(scale=0.5, size=3))


def _gains(name: str):
    g = default_gains(name)
    if name == "nonlinear":   # exercise the rate derivative too
        g = override_gains(g, ["rate_rp.kd=0.2", "rate_rp.tau_d=0.02", "rate_yaw.kd=0.05", "rate_yaw.tau_d=0.02"])
    return g


@pytest.mark.parametrize("vehicle", ["ingenuity", "demonstrator"])
@pytest.mark.parametrize("name", ["nonlinear", "baseline"])
def test_random_states_same_commands_as_reference(name, vehicle):
    model = HoverModel.load(vehicle)
    g = _gains(name) if vehicle == "ingenuity" else default_gains(name, vehicle)
    fast, ref = make_controller(name, model, g), REFERENCE[name](model, g)
    rng = np.random.default_rng(12)
    n_sat = np.zeros(4, int)
    worst = 0.0
    # sequences of related states (integrators, derivative filters and holds carry over), then resets
    for seq in range(30):
        st, sp = _random_state(rng), _random_setpoint(rng)
        for _ in range(40):
            st = VehicleState(st.position + 0.01 * rng.normal(size=3), st.velocity + 0.02 * rng.normal(size=3),
                              st.quaternion, st.rates + 0.05 * rng.normal(size=3))
            dt = DT * (0.5 + rng.random()) if seq % 3 == 0 else DT
            a, b = fast.step(st, sp, dt), ref.step(st, sp, dt)
            worst = max(worst, float(np.max(np.abs(a.u - b.u))))
            assert np.array_equal(a.saturated, b.saturated)
            n_sat += a.saturated
            ia, ib = fast.last_info(), ref._info
            for key in ib:
                assert np.allclose(ia[key], ib[key], rtol=0, atol=1e-9), key
        fast.reset()
        ref.reset()
    assert worst <= TOL, worst
    assert np.all(n_sat > 0), n_sat     # every channel's saturation (and hold) was exercised


def _truth(x: np.ndarray) -> VehicleState:
    R = quat_to_dcm(x[3:7])
    return VehicleState(position=x[0:3].copy(), velocity=R @ x[7:10], quaternion=x[3:7].copy(),
                        rates=x[10:13].copy())


def _shadow_flight(fast, ref, v, e, reference, duration, reset_at=None) -> tuple[float, np.ndarray]:
    plant = Plant(v, e)
    x = plant.hover_state(3.0, trim_hover(v, e))
    buf = np.empty_like(x)
    worst, n_sat = 0.0, np.zeros(4, int)
    for i in range(int(round(duration / DT))):
        t = i * DT
        if reset_at is not None and abs(t - reset_at) < DT / 2:
            fast.reset()
            ref.reset()
        st, sp = _truth(x), reference(t)
        a, b = fast.step(st, sp, DT), ref.step(st, sp, DT)
        worst = max(worst, float(np.max(np.abs(a.u - b.u))))
        assert np.array_equal(a.saturated, b.saturated), t
        n_sat += a.saturated
        for j in range(2):
            x = plant.step(x, a.u, t + j * 0.001, 0.001, buf).copy()
    return worst, n_sat


@pytest.mark.parametrize("name", ["nonlinear", "baseline"])
def test_scenario_flight_same_commands_as_reference(name):
    """large-steps (the baseline saturates its collectives there), with a reset in the middle of the flight."""
    v, e = params.load("ingenuity")
    model = HoverModel.load("ingenuity")
    sc = build("large-steps", Plant(v, e).resting_state()[2])
    g = _gains(name)
    worst, n_sat = _shadow_flight(make_controller(name, model, g), REFERENCE[name](model, g), v, e,
                                  sc.trajectory, sc.duration, reset_at=30.0)
    assert worst <= TOL, worst
    if name == "baseline":
        assert n_sat[0] > 0 and n_sat[3] > 0


def test_saturated_climb_same_commands_as_reference():
    """The collective-limited climb of the wind-up test: collective saturation and the vertical hold."""
    cmax = 0.175
    v, e = params.load("ingenuity")
    v = dataclasses.replace(v, collective_max=cmax)
    model = dataclasses.replace(HoverModel.load("ingenuity"), collective_limits=(v.collective_min, cmax))
    sp = Setpoint(position=np.array([0.0, 0.0, -9.0]))
    worst, n_sat = _shadow_flight(NonlinearController(model), ReferenceNonlinear(model), v, e,
                                  lambda t: sp, 8.0)
    assert worst <= TOL, worst
    assert n_sat[0] > 500   # > 1 s with the collective at its limit


def test_allocation_kernel_equals_allocator():
    rng = np.random.default_rng(3)
    for vehicle in ("ingenuity", "demonstrator"):
        al = Allocator(HoverModel.load(vehicle))
        u, sat, dem, ach = np.empty(4), np.empty(4, np.bool_), np.empty(4), np.empty(4)
        for _ in range(2000):
            d = rng.normal(size=4) * np.array([10.0, 0.5, 0.5, 0.1]) * rng.choice([0.01, 0.1, 1.0])
            ref = al.allocate(*d)
            k.allocate(al.consts, *d, u, sat, dem, ach)
            assert np.allclose(u, ref.u, rtol=0, atol=TOL)
            assert np.array_equal(sat, ref.saturated)
            assert np.allclose(ach, ref.achieved, rtol=1e-12, atol=1e-12)
            assert np.array_equal(dem, ref.demand)


@pytest.mark.parametrize("name", ["nonlinear", "baseline"])
def test_bad_input_is_a_controller_error(name):
    ctrl = make_controller(name, HoverModel.load("ingenuity"))
    st = _random_state(np.random.default_rng(0))
    sp = Setpoint(position=np.zeros(3))
    for bad_st, bad_sp, dt in (
        (VehicleState(st.position * math.nan, st.velocity, st.quaternion, st.rates), sp, DT),
        (st, Setpoint(position=np.array([0.0, math.inf, 0.0])), DT),
        (st, Setpoint(position=np.zeros(3), yaw=math.nan), DT),
        (st, sp, 0.0),
        (st, sp, -DT),
    ):
        with pytest.raises(ControllerError):
            ctrl.step(bad_st, bad_sp, dt)


def test_gain_structure_checked_at_construction():
    model = HoverModel.load("ingenuity")
    g = default_gains("nonlinear")
    with pytest.raises(ControllerError, match="velocity loops are PI"):
        make_controller("nonlinear", model, override_gains(g, ["vel_vertical.kd=0.1"]))
    b = default_gains("baseline")
    with pytest.raises(ControllerError, match="measured rate"):
        make_controller("baseline", model, dataclasses.replace(b, roll=b.roll.with_(derivative_on_measurement=False)))


def test_info_is_built_on_request_only():
    ctrl = make_controller("nonlinear", HoverModel.load("ingenuity"))
    cmd = ctrl.step(_random_state(np.random.default_rng(1)), Setpoint(position=np.zeros(3)), DT)
    assert cmd.info == {}
    info = ctrl.last_info()
    assert set(info) == {"v_ref", "a_c", "thrust", "w_d", "q_e", "demand", "achieved"}
    info["w_d"][0] = 1e9   # a copy: the controller's record is unchanged
    assert ctrl.last_info()["w_d"][0] != 1e9


def test_bench_prints_the_speedup_last():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, str(root / "bench" / "controller.py"), "--steps", "300", "--repeat", "1"],
                         capture_output=True, text=True, timeout=300, cwd=root)
    assert out.returncode == 0, out.stderr
    last = out.stdout.strip().splitlines()[-1].split()
    # the figure's form only (its size is the bench's to report; the structure that makes it is tested below)
    assert len(last) == 2 and last[0] == "controller_speedup" and math.isfinite(float(last[1]))
    assert float(last[1]) > 0
    bad = subprocess.run([sys.executable, str(root / "bench" / "controller.py"), "--steps", "0"],
                         capture_output=True, text=True, timeout=300, cwd=root)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


@pytest.mark.parametrize("name", ["nonlinear", "baseline"])
def test_each_step_is_one_call_of_one_compiled_kernel(name, monkeypatch):
    """What makes the compiled controller fast, checked structurally (the speed-up itself is bench/controller.py's
    figure): every step is exactly one call into a numba-compiled kernel, with arguments of one type signature
    (no re-specialisation, no object-mode fallback), whatever the state, setpoint or step."""
    from numba.core.registry import CPUDispatcher

    kernel = getattr(k, f"{name}_step")
    assert isinstance(kernel, CPUDispatcher) and kernel.targetoptions.get("nopython") is True
    ctrl = make_controller(name, HoverModel.load("ingenuity"), default_gains(name))
    rng = np.random.default_rng(5)
    ctrl.step(_random_state(rng), _random_setpoint(rng), DT)            # compiled (or loaded) here
    sigs = list(kernel.signatures)
    calls = []

    def counted(*a):
        calls.append(1)
        return kernel(*a)

    monkeypatch.setattr(k, f"{name}_step", counted)
    n = 200
    for i in range(n):
        ctrl.step(_random_state(rng), _random_setpoint(rng), DT * (0.5 + rng.random()) if i % 2 else DT)
        if i % 50 == 0:
            ctrl.reset()
    assert len(calls) == n
    assert list(kernel.signatures) == sigs and len(sigs) >= 1, kernel.signatures
