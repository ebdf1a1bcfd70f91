"""Allocation (eq. 12, 13, 15) and the controller interface."""

import math

import numpy as np
import pytest

from autopilot.control.allocation import Allocator
from autopilot.control.base import ControllerError, Setpoint, VehicleState
from autopilot.control.gains import GainError, override_gains
from autopilot.control.nonlinear import dcm_to_quat, desired_attitude, quat_mul
from autopilot.control.registry import make_controller
from autopilot.hover_model import HoverModel, HoverModelError


@pytest.fixture(scope="module", params=["ingenuity", "demonstrator"])
def model(request):
    return HoverModel.load(request.param)


def test_mixing_matrices_invert_the_control_derivatives(model):
    al = Allocator(model)
    D = model.force_moment_derivatives()
    assert np.allclose(al.M_col_inv @ al.M_col, np.eye(2))
    assert np.allclose(al.M_cyc_inv @ al.M_cyc, np.eye(2))
    # small demand: round trip through the linear model reproduces it (thrust and yaw exactly,
    # roll/pitch through the cyclic block; the cross terms of D are what the block structure ignores)
    dem = np.array([0.2, 0.01, -0.02, 0.005])
    a = al.allocate(*dem)
    assert not a.any_saturated
    achieved = D @ (a.u - model.u_trim)
    assert achieved[0] == pytest.approx(dem[0], rel=1e-6, abs=1e-9)
    assert achieved[3] == pytest.approx(dem[3], rel=0.05, abs=2e-4)
    assert np.allclose(achieved[1:3], dem[1:3], rtol=0.05, atol=2e-4)


def test_demonstrator_mixes_cyclic_only_through_the_lower_rotor():
    m = HoverModel.load("demonstrator")
    assert not m.cyclic_on_upper and m.gravity == pytest.approx(9.81)
    al = Allocator(m)
    assert np.all(np.isfinite(al.M_cyc_inv))


def test_saturation_priorities_and_reporting():
    m = HoverModel.load("ingenuity")
    al = Allocator(m)
    cmin, cmax = m.collective_limits
    # huge climb demand: collective at its limit, yaw loses its authority first
    a = al.allocate(100.0, 0.0, 0.0, 1.0)
    assert a.saturated[0] and a.saturated[3]
    assert a.u[0] + a.u[3] <= cmax and a.u[0] - a.u[3] >= cmin
    assert a.u[0] == pytest.approx(cmax, abs=1e-6)
    # cyclic beyond +-10 deg: both axes scaled together, direction kept
    a = al.allocate(0.0, 50.0, 25.0, 0.0)
    assert a.saturated[1] and a.saturated[2] and not a.saturated[0]
    lc, ls = a.u[1], a.u[2]
    assert max(abs(lc), abs(ls)) == pytest.approx(m.cyclic_limit, rel=1e-6)
    free = al.M_cyc_inv @ np.array([50.0, 25.0])
    assert math.atan2(ls, lc) == pytest.approx(math.atan2(free[1], free[0]), abs=1e-9)


def _hover_state(z=-3.0):
    return VehicleState(position=np.array([0.0, 0.0, z]), velocity=np.zeros(3),
                        quaternion=np.array([1.0, 0.0, 0.0, 0.0]), rates=np.zeros(3))


@pytest.mark.parametrize("name", ["baseline", "nonlinear"])
def test_at_the_setpoint_both_controllers_command_trim(name, model):
    ctrl = make_controller(name, model)
    for _ in range(5):
        cmd = ctrl.step(_hover_state(), Setpoint(position=np.array([0.0, 0.0, -3.0])), 0.002)
    assert np.allclose(cmd.u, model.u_trim, atol=1e-9)
    assert not cmd.saturated.any()


@pytest.mark.parametrize("name", ["baseline", "nonlinear"])
def test_position_error_tilts_toward_the_target(name):
    m = HoverModel.load("ingenuity")
    ctrl = make_controller(name, m)
    cmd = ctrl.step(_hover_state(), Setpoint(position=np.array([1.0, 0.0, -3.0])), 0.002)
    du = cmd.u - m.u_trim
    assert du[2] < 0  # target north: nose-down longitudinal cyclic
    ctrl.reset()
    cmd = ctrl.step(_hover_state(), Setpoint(position=np.array([0.0, 0.0, -4.0])), 0.002)
    assert cmd.u[0] > m.u_trim[0]  # target above: more collective


def test_unknown_controller_and_bad_gains():
    m = HoverModel.load("ingenuity")
    with pytest.raises(ControllerError, match="unknown controller"):
        make_controller("pid9000", m)
    g = make_controller("nonlinear", m).gains
    assert override_gains(g, ["rate_rp.kp=20", "k_att_rp=3"]).rate_rp.kp == 20
    for bad in (["rate_rp.bogus=1"], ["nope=1"], ["rate_rp.kp=x"], ["k_att_rp.kp=1"], ["rate_rp.tau_d=-1"]):
        with pytest.raises(GainError):
            override_gains(g, bad)
    with pytest.raises(HoverModelError):
        HoverModel.load("zeppelin")


def test_desired_attitude_and_quaternion_error_conventions():
    m, g = 1.8, 3.71
    # hover force (NED): thrust up; desired attitude level with the requested heading
    for yaw in (0.0, 0.7, -2.5):
        R = desired_attitude(np.array([0.0, 0.0, -m * g]), yaw)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
        assert np.allclose(R[:, 2], [0, 0, 1])
        assert math.atan2(R[1, 0], R[0, 0]) == pytest.approx(yaw)
    # force with a northward component: the body z axis tilts so thrust (-z) points north
    R = desired_attitude(np.array([1.0, 0.0, -m * g]), 0.0)
    assert (-R[:, 2])[0] > 0
    # q and -q are the same rotation: the error's scalar sign is handled by sgn(q_e0)
    q = dcm_to_quat(R)
    qe = quat_mul(np.array([q[0], -q[1], -q[2], -q[3]]), q)
    assert np.allclose(qe, [1, 0, 0, 0], atol=1e-12)
