"""Fast unit tests of the controllers' attitude conventions (issue 6 mutation findings).

* The nonlinear controller's attitude error is q^-1 (x) q_p, in *body* axes: on a vehicle yawed 90 deg a
  small tilt demand must give a rate demand along the body axis of that tilt (taking the error in world
  axes, q_p (x) q^-1, would put it on the other body axis).
* The baseline's heading error sign: a heading setpoint to the right (east of north) commands a positive
  yaw moment, which yaws the plant to the right.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.control.base import Setpoint, VehicleState
from autopilot.control.registry import make_controller
from autopilot.hover_model import HoverModel
from sitl import params
from sitl.plant import Plant, euler_to_quat

DT = 0.002


@pytest.fixture(scope="module")
def model():
    return HoverModel.load("ingenuity")


def state(yaw: float = 0.0, roll: float = 0.0, pitch: float = 0.0) -> VehicleState:
    return VehicleState(position=np.array([0.0, 0.0, -3.0]), velocity=np.zeros(3),
                        quaternion=euler_to_quat(roll, pitch, yaw), rates=np.zeros(3))


@pytest.mark.parametrize("yaw", [math.pi / 2, 0.0, -math.pi / 2, math.pi])
def test_rate_demand_of_a_small_tilt_lies_along_the_body_axis(model, yaw):
    """Target 0.5 m north, heading held: thrust must tilt north.  Facing east (yaw 90 deg) north is to the
    left, so the demand is a pure negative roll rate; facing north it is a pure negative pitch rate (nose
    down).  (At headings between these the desired attitude's heading construction adds a second-order
    yaw term, so the test uses the four headings where north lies in a body symmetry plane.)"""
    ctrl = make_controller("nonlinear", model)
    ctrl.step(state(yaw), Setpoint(position=np.array([0.5, 0.0, -3.0]), yaw=yaw), DT)
    info = ctrl.last_info()
    w_d, a_c = info["w_d"], info["a_c"]
    g = ctrl.gains
    assert a_c[0] > 0 and abs(a_c[1]) < 1e-12          # acceleration demand toward north only
    tilt = math.atan2(math.hypot(a_c[0], a_c[1]), model.gravity - a_c[2])
    assert tilt > math.radians(0.5)
    # body axes of the rotation that tilts -z (thrust) toward north, for a vehicle at this heading:
    # north in body axes is (cos yaw, -sin yaw, 0); thrust tilts toward it by a rotation about
    # body z x north_body ... = (sin yaw, cos yaw, 0) with a negative angle
    axis = np.array([math.sin(yaw), math.cos(yaw), 0.0])
    expect = -2.0 * math.sin(tilt / 2.0) * np.array([g.k_att_rp, g.k_att_rp, g.k_att_yaw]) * axis
    np.testing.assert_allclose(w_d, expect, rtol=1e-9, atol=1e-12)
    if yaw == math.pi / 2:
        assert w_d[0] < 0 and abs(w_d[1]) < 1e-9 * abs(w_d[0]) and abs(w_d[2]) < 1e-9 * abs(w_d[0])


def test_world_axes_error_would_fail_this_test(model):
    """The world-axes error (the mutation the issue found surviving) predicts the other body axis."""
    from autopilot.control.nonlinear import dcm_to_quat, desired_attitude, quat_mul

    q = euler_to_quat(0.0, 0.0, math.pi / 2)
    f_c = model.mass * np.array([0.2, 0.0, -model.gravity])
    q_p = dcm_to_quat(desired_attitude(f_c, math.pi / 2))
    qinv = np.array([q[0], -q[1], -q[2], -q[3]])
    body = quat_mul(qinv, q_p)[1:]
    world = quat_mul(q_p, qinv)[1:]
    assert abs(body[0]) > 1e-3 and abs(body[1]) < 1e-12     # body: roll
    assert abs(world[1]) > 1e-3 and abs(world[0]) < 1e-12   # world: about east, i.e. body pitch here


def _yaw_acceleration(u: np.ndarray) -> float:
    v, e = params.load("ingenuity")
    plant = Plant(v, e)
    x = plant.hover_state(3.0)
    servo = np.empty(6)
    from sitl import model as sm

    sm.mix(np.asarray(u, float), plant.consts, servo)
    x[17:23] = servo           # servos at the commanded position: the moment acts now
    xdot, _ = plant.derivatives(x, u)
    return float(xdot[12])


@pytest.mark.parametrize("name", ["baseline", "nonlinear"])
@pytest.mark.parametrize("yaw, yaw_sp, sign", [(0.0, 0.3, 1.0), (0.3, 0.0, -1.0),
                                               (3.0, -3.0, 1.0), (-3.0, 3.0, -1.0)])
def test_heading_error_sign(model, name, yaw, yaw_sp, sign):
    """Shortest way round (3.0 -> -3.0 rad is +0.28 rad): yaw moment and the plant's yaw acceleration
    have the sign of the wrapped heading error."""
    ctrl = make_controller(name, model)
    cmd = ctrl.step(state(yaw), Setpoint(position=np.array([0.0, 0.0, -3.0]), yaw=yaw_sp), DT)
    demand = ctrl.last_info()["demand"]
    assert sign * demand[3] > 0
    assert sign * (cmd.u[3] - model.u_trim[3]) > 0
    assert sign * (_yaw_acceleration(cmd.u) - _yaw_acceleration(model.u_trim)) > 0
