"""HIL codec and link facts that no other test reads (issue 14, the mutation probe's survivors).

- HIL_STATE_QUATERNION, the truth PX4 asks for: decoded by pymavlink (an independent decoder), velocity is in
  cm/s, altitude in mm above the home altitude (NED down negated), lat/lon in degE7 on the Mars sphere about
  home (east scaled by cos(lat)), acceleration in mG.
- The simulator end of the link: a command that says disarmed gives the plant its idle (minimum) collective
  and no cyclic, whatever the controls carry; the same controls armed give the commanded blade angles.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mav
from test_hil import _simlink_pair, _ticks

from autopilot import mavlink_hil as M
from autopilot.actuators import COLL_MAX, COLL_MIN
from autopilot.geodesy import MARS_RADIUS_M
from autopilot.inputs import TruthSample
from sitl.launch import release_instance

HOME = (18.4447, 77.4508, -2569.0)            # Jezero-like: lat, lon (deg), altitude (m)


def _decode(frame: bytes):
    return mav.MAVLink(None).decode(bytearray(frame))


@pytest.mark.parametrize("vel", [(1.23, -4.56, 0.78), (-0.07, 0.31, -2.5), (400.0, -400.0, 0.0)])
def test_hil_state_quaternion_units_as_pymavlink_reads_them(vel):
    pos = (120.0, -35.5, -7.25)                 # NED m from home: 7.25 m up
    s = TruthSample(4_000_000, pos, vel, (0.9, 0.1, -0.2, 0.3), (0.01, -0.02, 0.03))
    w = M.Writer(1, 200)
    M.add_hil_state_quaternion(w, s, HOME[0], HOME[1], HOME[2], MARS_RADIUS_M, accel_ned=(0.5, -1.0, -3.72))
    m = _decode(w.take())
    assert m.get_type() == "HIL_STATE_QUATERNION" and m.time_usec == 4_000_000
    # velocity: cm/s, NED, saturated to int16
    want = [max(-32768, min(32767, round(v * 100.0))) for v in vel]
    assert [m.vx, m.vy, m.vz] == want
    # altitude: mm, up positive (home altitude minus NED down)
    assert m.alt == round((HOME[2] + 7.25) * 1000.0)
    # position on the Mars sphere: 1 m north = 1/R rad, 1 m east = 1/(R cos lat) rad
    lat = HOME[0] + math.degrees(pos[0] / MARS_RADIUS_M)
    lon = HOME[1] + math.degrees(pos[1] / (MARS_RADIUS_M * math.cos(math.radians(HOME[0]))))
    assert abs(m.lat - lat * 1e7) <= 1 and abs(m.lon - lon * 1e7) <= 1
    assert abs(m.lon - HOME[1] * 1e7) > abs(m.lat - HOME[0] * 1e7) * 0.2   # east offset not dropped
    # acceleration: mG (standard gravity), attitude and rates as given
    assert [m.xacc, m.yacc, m.zacc] == [round(a * 1000.0 / 9.80665) for a in (0.5, -1.0, -3.72)]
    assert np.allclose(m.attitude_quaternion, (0.9, 0.1, -0.2, 0.3), atol=1e-7)
    assert np.allclose([m.rollspeed, m.pitchspeed, m.yawspeed], (0.01, -0.02, 0.03), atol=1e-7)


def test_disarmed_commands_give_the_plant_idle_collective():
    """sitl/hil.py decodes the armed bit of HIL_ACTUATOR_CONTROLS: disarmed -> the plant's minimum collective and
    zero cyclic and differential collective, even for controls that would command mid collective; armed -> the
    channels' blade angles."""
    from sitl.hil import SitlConfig, build_plant_side

    side, x0, duration, _keep = build_plant_side(SitlConfig())
    side.start(x0, duration, keep=False)
    idle = side.idle_collective
    link, c, inst = _simlink_pair(M.MAV_AUTOPILOT_GENERIC, [])
    try:
        _ticks(link, c, 4)
        w = M.Writer(1, 1)
        ctrl_mid = [0.0] * 16                   # channel 0 at 0: the middle of [-4, 18] deg, 7 deg
        ctrl_odd = [0.5, 0.3, -0.2, 0.4] + [1.0] * 12
        M.add_actuator_controls(w, 0, ctrl_mid, False)
        M.add_actuator_controls(w, 2000, ctrl_odd, False)
        M.add_actuator_controls(w, 4000, ctrl_mid, True)
        c.sendall(w.take())
        got = []
        for t in (0, 2000, 4000):
            controls, armed, _ = link.recv_command(t)
            side.command(controls, armed)
            got.append((armed, side.u_applied.copy()))
        for armed, u in got[:2]:
            assert not armed
            assert u[0] == idle and u[0] < math.radians(0.0) and tuple(u[1:]) == (0.0, 0.0, 0.0)
        armed, u = got[2]
        assert armed and u[0] == pytest.approx(0.5 * (COLL_MIN + COLL_MAX)) and u[0] > idle + math.radians(10.0)
    finally:
        c.close()
        link.close()
        release_instance(inst)


def test_sitl_drops_commands_from_the_future_and_stale_ones():
    """X10/X11: a HIL_ACTUATOR_CONTROLS stamped after the last HIL_SENSOR sent (even one tick after) answers
    nothing and is counted; one stamped before the tick waited for (even one tick before) is stale: counted,
    not taken as that tick's answer."""
    link, c, inst = _simlink_pair(M.MAV_AUTOPILOT_GENERIC, [])
    try:
        _ticks(link, c, 3)                          # ticks at 0, 2000, 4000 us sent
        w = M.Writer(1, 1)
        M.add_actuator_controls(w, 6000, [0.7] * 16, True)      # one tick after the last sent: from the future
        M.add_actuator_controls(w, 0, [0.1] * 16, True)         # answers tick 0
        c.sendall(w.take())
        controls, _armed, _ = link.recv_command(0)
        assert controls[0] == pytest.approx(0.1) and link.counts["future_commands"] == 1
        M.add_actuator_controls(w, 0, [0.3] * 16, True)         # stale for tick 2000 (one tick old)
        M.add_actuator_controls(w, 2000, [0.9] * 16, True)
        c.sendall(w.take())
        controls, _armed, _ = link.recv_command(2000)
        assert controls[0] == pytest.approx(0.9) and link.counts["stale_commands"] == 1
    finally:
        c.close()
        link.close()
        release_instance(inst)


def test_truth_belongs_to_the_tick_it_came_with():
    """X16: an ODOMETRY answers the tick it arrives with; the next tick without one carries no truth (a core on
    its filter asks for the launch pad once; a stale truth must not look like a fresh one)."""
    from test_hil import IMU, TRUTH

    from autopilot.hil_link import HilLink

    link = HilLink(truth="once")
    w = M.Writer(1, 200)
    M.add_odometry(w, TRUTH._replace(t_us=2000))
    M.add_hil_sensor(w, IMU._replace(t_us=2000))
    M.add_hil_sensor(w, IMU._replace(t_us=4000))
    ticks = [t for t in (link._handle(f) for f in M.Parser().feed(w.take())) if t is not None]
    assert [t.t_us for t in ticks] == [2000, 4000]
    assert ticks[0].truth is not None and ticks[0].truth.position == TRUTH.position and ticks[1].truth is None


def test_a_repeated_hil_sensor_stamp_is_not_a_second_tick():
    """X13: a HIL_SENSOR with the stamp of the tick before (a duplicate) is counted out of order, not a new tick."""
    from test_hil import IMU

    from autopilot.hil_link import HilLink

    link = HilLink(truth="none")
    w = M.Writer(1, 200)
    for t in (2000, 2000, 4000):
        M.add_hil_sensor(w, IMU._replace(t_us=t))
    ticks = [t for t in (link._handle(f) for f in M.Parser().feed(w.take())) if t is not None]
    assert [t.t_us for t in ticks] == [2000, 4000] and link.counts["out_of_order"] == 1
