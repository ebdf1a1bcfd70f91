"""The plant side's compiled tick (issue 15): the vectorised cosine of the turbulence, the wind kernel against
the independent numpy evaluation, the in-process shell's fused tick against the composed calls the lockstep
shell makes (bit for bit), and the stability checks' words from the record kernel."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from autopilot.control.base import Setpoint
from autopilot.control.registry import make_controller
from autopilot.control.tuning_defaults import default_gains
from autopilot.core import CONTROL_RATE, TrajectoryGuidance
from autopilot.hil_link import build_core, initial_condition
from autopilot.hover_model import HoverModel
from sitl import params as P
from sitl.analysis.trim import trim_hover
from sitl.environment.wind import WindField, cos_array, wind_kernel
from sitl.plant import Plant, euler_to_quat
from sitl.runner import InProcessRunner, PlantSide
from sitl.sensors import SensorParams, SensorSuite

V, E = P.preset("ingenuity")
E_TURB = dataclasses.replace(E, turbulence_intensity=0.8, wind_north=2.0, wind_east=-1.0, gust_speed=4.0,
                             gust_direction=0.5, gust_start=0.5, gust_duration=1.0, gust_rise_time=0.3)
E_TURB_STEADY = (2.0, -1.0, 0.0)


def test_vectorised_cosine_matches_libm():
    rng = np.random.default_rng(0)
    for scale in (1.0, 10.0, 1e3, 1e5, 2e6):
        x = rng.uniform(-scale, scale, 20000)
        out = np.empty_like(x)
        cos_array(x, out)
        assert np.abs(out - np.cos(x)).max() <= 3e-16, scale
    x = np.array([0.0, math.pi / 4, math.pi / 2, math.pi, 1.5 * math.pi, -math.pi / 2, 2e6 + 0.1])
    out = np.empty_like(x)
    cos_array(x, out)
    np.testing.assert_allclose(out, np.cos(x), rtol=0, atol=3e-16)
    bad = np.array([math.nan, math.inf, -math.inf])
    cos_array(bad, out[:3])
    assert np.isnan(out[:3]).all()


def test_wind_kernel_equals_the_numpy_batch_evaluation():
    wf = WindField.from_params(E_TURB, seed=3)
    rng = np.random.default_rng(1)
    t = rng.uniform(0.0, 2.0, 500)
    pos = rng.normal(0.0, 5.0, (500, 3))
    ref = wf.velocity_batch(t, pos)            # steady + gust + turbulence in numpy (matrix products)
    W, out = wf.packed(), np.empty(3)
    got = np.empty_like(ref)
    for i in range(len(t)):
        wind_kernel(t[i], pos[i, 0], pos[i, 1], pos[i, 2], W, out)
        got[i] = out
        np.testing.assert_array_equal(wf.velocity(t[i], pos[i]), out)     # the Python entry is the kernel
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    assert np.abs(got - np.array(E_TURB_STEADY)).max() > 0.5                  # the turbulence and the gust act


def _core(feedback):
    model = HoverModel.load("ingenuity")
    ctrl = make_controller("nonlinear", model, default_gains("nonlinear", "ingenuity"))
    x0 = Plant(V, E).hover_state(3.0, trim_hover(V, E))
    ref = np.array([0.0, 0.0, x0[2], 0.0])

    def traj(t):
        return Setpoint(position=ref[:3] + np.array([0.0, 0.3 * min(t, 1.0), 0.0]), yaw=0.0)

    return build_core(model, ctrl, TrajectoryGuidance(traj), feedback), x0


@pytest.mark.parametrize("feedback", ["truth"])      # (the sensors run too: their derivative, dispatch)
def test_fused_tick_is_the_composed_calls_bit_for_bit(feedback):
    duration = 1.5
    core, x0 = _core(feedback)
    u0 = np.asarray(trim_hover(V, E).u, dtype=float)
    fused = InProcessRunner(V, E_TURB, core, seed=5, sensors=SensorSuite(SensorParams(), 5, V), u0=u0)
    a = fused.run(x0, duration, on_ground=False)

    core, _ = _core(feedback)                  # the same flight through observe/advance/command_u/record
    side = PlantSide(V, E_TURB, 5, sensors=SensorSuite(SensorParams(), 5, V), u0=u0)
    side.start(x0, duration)
    t_us, samples, truth = side.observe()
    pos, yaw = initial_condition(truth)
    core.reset(0, pos, yaw, on_ground=False, armed=True)
    side.want_truth = feedback == "truth"
    while True:
        out = core.step(t_us, samples, truth)
        sp, st, sat = core.record.setpoint, core.record.state, out.saturated
        side.advance()
        side.command_u(out.u, out.armed)
        if not side.record((sp.position[0], sp.position[1], sp.position[2], sp.yaw),
                           (st.position, st.velocity, st.quaternion), bool(sat.any())):
            break
        t_us, samples, truth = side.observe()
    b = side.finish()
    assert a.stable and b.stable and len(a.t) == duration * CONTROL_RATE + 1
    for name in ("t", "state", "ref", "u", "saturated", "wind", "est"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert np.ptp(a.state[:, 1]) > 0.05 and np.ptp(a.wind[:, 0]) > 0.5        # it flew, in a moving wind


def _side(x0, duration=0.1, keep=True):
    side = PlantSide(V, E, 0)
    side.start(x0, duration, keep=keep)
    return side


def _tick(side, sp=None, u=None):
    side.observe()
    side.advance()
    side.command_u(side.idle_u if u is None else u, True)
    return side.record(sp)


def test_record_kernel_reports_tilt_position_error_and_non_finite_state():
    plant = Plant(V, E)
    x = plant.hover_state(3.0)
    x[3:7] = euler_to_quat(math.radians(80.0), 0.0, 0.0)
    side = _side(x)
    assert not _tick(side)
    assert side.reason.startswith("tilt 80 deg at t = 0.00 s"), side.reason

    side = _side(plant.hover_state(3.0))
    assert _tick(side, (0.0, 0.0, -3.0, 0.0))
    assert not _tick(side, (60.0, 0.0, -3.0, 0.0))
    assert side.reason.startswith("position error 60 m at t = 0.00 s"), side.reason
    assert side.finish().ref[-1, 0] == 60.0

    x = plant.hover_state(3.0)
    x[7] = math.nan
    side = _side(x)
    assert not _tick(side)
    assert side.reason.startswith("non-finite state"), side.reason


def test_chatter_window_counts_jumps_and_the_ring_log_keeps_the_last_ticks():
    tr = trim_hover(V, E)
    x = Plant(V, E).hover_state(3.0, tr)
    u_lo = np.array([math.radians(-3.0), 0.0, 0.0, 0.0])
    u_hi = np.array([math.radians(17.0), 0.0, 0.0, 0.0])
    side = _side(x, duration=None, keep=False)
    for k in range(20):                             # bang-bang collective: a jump every tick from the 2nd on
        if not _tick(side, None, u_hi if k % 2 else u_lo):
            break
    assert not side.stable and side.reason.startswith("limit cycle: 11 actuator commands jumped"), side.reason
    side = _side(x, duration=None, keep=False)
    n = side.RING + 300
    u_trim = np.asarray(tr.u, dtype=float)
    for _ in range(n):
        assert _tick(side, None, u_trim)
    log = side.finish()
    assert len(log.t) == side.RING
    np.testing.assert_allclose(log.t, np.arange(n - side.RING, n) / CONTROL_RATE, rtol=0, atol=1e-12)
