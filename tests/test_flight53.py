"""Flight 53 replayed (``flight53``: Ingenuity's 53rd flight scaled -- 10 m up, 40 m north at up to 2.5 m/s,
land -- with the navigation-camera stamps drifting from the IMU clock from t = 28 s, ``cam_desync_at_s`` at
``cam_desync_rate`` 1 %: images and IMU data fall out of sync), closed loop with the filter, in both shells.

The flight software's answer is Ingenuity's: the camera time checks' image/IMU consistency test latches
("imu_mismatch"), the navigator's camera-time failsafe (FS_VIS_ACTION, default land) announces it and lands at
once where the vehicle is, in its LAND mode -- the same code in the in-process shell and in the autopilot
process (``autopilot.navigation.planned``).  Figures (from the scenario JSON, ``camera_time_fault``): detection
delay after the fault, landing distance from the point of detection (horizontal, truth), time from detection
to touchdown, max tilt in the air.

Default set: the whole flight in process (to just past the touchdown) and the lockstep shell to
``T_LOCK`` (past the latch, into the landing), bit for bit equal; slow: the lockstep flight to the touchdown.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot.control.base import VehicleState
from autopilot.hover_model import HoverModel
from autopilot.navigation import Navigator, NavParams
from autopilot.vehicle_api import MissionItem, Mode
from sitl.scenarios import FLIGHT53_DESYNC_AT_S, NAMES, build
from sitl.scenarios.run import run_scenario

F = FLIGHT53_DESYNC_AT_S
T_END = 48.0            # s: in process, past the touchdown (measured at 46.45 s; the plan lands at 52 s)
T_LOCK = 35.0           # s: lockstep in the default set, 2 s into the landing (latch at 32.93 s)
CAUSE = "Failsafe: vision/IMU desync (camera time check: imu_mismatch): landing"
FRAME = 0.034           # s


def _fly(shell: str, duration: float) -> dict:
    return run_scenario("flight53", "nonlinear", seed=0, feedback="ekf", shell=shell, duration=duration)


@pytest.fixture(scope="module")
def flights():
    with ThreadPoolExecutor(1) as pool:      # the two processes fly while this one flies in process
        lock = pool.submit(_fly, "lockstep", T_LOCK)
        inproc = _fly("inprocess", T_END)
        return inproc, lock.result()


def test_flight53_is_a_registered_scenario_with_the_desync():
    assert "flight53" in NAMES
    sc = build("flight53", -0.2)
    assert sc.start == "ground" and sc.land_at == 52.0
    assert sc.env_defaults == {"cam_desync_at_s": F}
    # the desync starts 68 % of the way along the 40 m leg, at cruise (Flight 53: 142.5 of 203 m)
    p, v = sc.trajectory(F).position, sc.trajectory(F).velocity
    assert 0.6 < p[0] / 40.0 < 0.75 and 2.0 < v[0] <= 2.5 and p[2] == pytest.approx(-10.0)
    assert max(float(sc.trajectory(t).velocity[0]) for t in np.arange(10.0, 40.0, 0.1)) <= 2.5 + 1e-9


def test_the_desync_is_detected_and_the_vehicle_lands_at_once(flights):
    a, _ = flights
    ctf = a["camera_time_fault"]
    print(f"\nflight53 in process: latched {ctf['reason']} at {ctf['t_s']:.2f} s ({ctf['detection_after_fault_s']:.2f} s "
          f"after the desync, stamp offset {1e3 * ctf['stamp_offset_at_detection_s']:.1f} ms), LAND from "
          f"{ctf['landing_from_s']:.2f} s, touchdown {ctf['touchdown_s']:.2f} s "
          f"({ctf['touchdown_after_detection_s']:.2f} s after detection, {ctf['landing_distance_m']:.2f} m from "
          f"the point of detection), max tilt in the air {ctf['max_tilt_after_fault_deg']:.1f} deg, "
          f"touchdown {ctf['touchdown_max_tilt_deg']:.1f} deg; {ctf['statustext']}")
    # detected by the image/IMU consistency test once the drift nears a frame (measured 4.93 s, 49 ms)
    assert ctf["reason"] == "imu_mismatch" and ctf["fault_at_s"] == F
    assert 1.0 < ctf["detection_after_fault_s"] < 8.0
    assert 0.5 * FRAME < ctf["stamp_offset_at_detection_s"] < 2.5 * FRAME
    # immediate: the failsafe acts at the navigator's next status read (<= 0.1 s), announced, in LAND
    assert 0.0 <= ctf["landing_from_s"] - ctf["t_s"] <= 0.1 + 1e-9
    assert ctf["mode"] == "LAND" and ctf["statustext"][0] == CAUSE
    assert "Landed: touchdown detected, disarming" in ctf["statustext"]
    assert a["landed"] is True
    # landed near the point of detection, long before the plan's own landing (measured 2.10 m, 13.52 s)
    assert ctf["landing_distance_m"] < 4.0
    assert 8.0 < ctf["touchdown_after_detection_s"] < 16.0
    assert ctf["touchdown_s"] < 52.0 - 3.0
    log = a["_log"]
    i = int(np.searchsorted(log.t, ctf["touchdown_s"]))
    assert log.state[i, 0] < 40.0 - 1.0            # short of the plan's end point (40 m north)
    assert ctf["max_tilt_after_fault_deg"] < 10.0  # measured 7.6 (braking from 2.3 m/s in LAND)


def test_the_lockstep_shell_flies_the_same_response_bit_for_bit(flights):
    a, b = flights
    ca, cb = a["camera_time_fault"], b["camera_time_fault"]
    for k in ("reason", "t_s", "landing_from_s", "mode", "fault_at_s", "detection_after_fault_s",
              "stamp_offset_at_detection_s"):
        assert ca[k] == cb[k], k
    assert cb["statustext"][0] == CAUSE and cb["touchdown_s"] is None          # (cut before the touchdown)
    la, lb = a["_log"], b["_log"]
    n = len(lb.t)
    assert n == int(T_LOCK * 500) + 1 and np.array_equal(la.t[:n], lb.t)
    assert np.array_equal(la.state[:n], lb.state) and np.array_equal(la.u[:n], lb.u)
    assert np.array_equal(la.ref[:n], lb.ref) and np.array_equal(la.est[:n], lb.est, equal_nan=True)


@pytest.mark.slow
def test_the_lockstep_shell_lands_the_same_to_the_touchdown(flights):
    """The two processes to just past the touchdown: the same figures, the same flight bit for bit."""
    a, _ = flights
    b = _fly("lockstep", T_END)
    assert {k: v for k, v in b["camera_time_fault"].items()} == a["camera_time_fault"]
    assert b["landed"] is True
    assert np.array_equal(a["_log"].state, b["_log"].state)
    assert np.array_equal(a["_log"].est, b["_log"].est, equal_nan=True)


# ---- the navigator's failsafe on its own (missions): a fake filter whose time checks latch
class _Est:
    def __init__(self):
        self.camera = True
        self.reason = ""

    @property
    def status(self):
        return SimpleNamespace(healthy=True, aligned=True, reasons=(), on_ground=False, range=None, flow=None,
                               ground=None, time_checks=SimpleNamespace(fault_reason=self.reason))

    def set_camera_enabled(self, enabled):
        self.camera = enabled


class _Core:
    def __init__(self, est):
        self.model = HoverModel.load("ingenuity")
        self.armed = False
        self.record = SimpleNamespace(command=None)
        self.estimator = est
        self.feedback = "ekf"

    def arm(self):
        self.armed = True

    def disarm(self):
        self.armed = False


def _state(z):
    return VehicleState(np.array([0.0, 0.0, z]), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))


def _mission_in_flight(action):
    est = _Est()
    nav = Navigator(_Core(est), NavParams(fs_vis_action=float(action)))
    items = [MissionItem(seq=0, command=22, frame=3, z=5.0),                            # takeoff to 5 m
             MissionItem(seq=1, command=16, frame=3, x=0.0, y=0.0, z=5.0, param1=30.0)]  # hold there 30 s
    assert nav.set_mission(items).code == 0
    t = 0.0
    nav.update(t, _state(-0.19), True)
    assert nav.set_mode(Mode.AUTO).code == 0 and nav.arm().code == 0
    while t < 5.0:
        t += 0.002
        nav.update(t, _state(-0.19 - max(0.0, t - 2.5)), False)      # lifted off after the spin-up
    assert nav.flying and nav.mode == Mode.AUTO
    nav.drain_events()
    return nav, est, t


def _texts(nav):
    return [e.text for e in nav.drain_events() if e.kind == "statustext"]


@pytest.mark.parametrize("action, mode, said", [
    (1, Mode.LAND, "landing"), (2, Mode.LAND, "landing"),        # RTL lands too: no position aiding left
    (3, Mode.AUTO, "continuing mission"), (0, Mode.AUTO, "no action (disabled)"),
])
def test_the_navigator_acts_on_a_latched_time_check_within_one_status_read(action, mode, said):
    nav, est, t = _mission_in_flight(action)
    est.reason = "imu_mismatch"
    t0 = t
    while t < t0 + 0.1 + 0.004:        # the navigator reads the filter's status every 0.1 s
        t += 0.002
        nav.update(t, _state(-2.0), False)
    assert nav.mode == mode
    assert _texts(nav) == [f"Failsafe: vision/IMU desync (camera time check: imu_mismatch): {said}"]
    assert nav.status().failsafe.startswith("vision/IMU desync")
    for _ in range(200):               # once per latch
        t += 0.002
        nav.update(t, _state(-2.0), False)
    assert not any("desync" in x for x in _texts(nav))
    assert math.isfinite(t)


class _ArmWhenReady:
    """Guidance wrapper for a mission on the filter: upload, AUTO, then arm as soon as the navigator's pre-arm
    checks pass (the filter levels first), then the navigator; the STATUSTEXTs and modes kept."""

    def __init__(self, nav, items):
        self.nav, self.items = nav, items
        self.texts: list[tuple[float, str]] = []
        self.modes: list[tuple[float, Mode]] = []
        self.armed_at = None

    def update(self, t, est, landed):
        nav = self.nav
        if t >= 0.1 and not nav.ex.items:
            assert nav.set_mission(self.items).code == 0 and nav.set_mode(Mode.AUTO).code == 0
        if nav.ex.items and self.armed_at is None and t >= 1.0 and nav.arm().code == 0:
            self.armed_at = t
        out = nav.update(t, est, landed)
        self.texts.extend((t, e.text) for e in nav.drain_events() if e.kind == "statustext")
        if not self.modes or self.modes[-1][1] != nav.mode:
            self.modes.append((t, nav.mode))
        return out


@pytest.mark.slow
def test_a_mission_on_the_filter_lands_when_the_camera_desyncs():
    """The mission path (the autopilot process with a ground station): an AUTO mission 40 m north at
    2 m/s on the navigation filter, the camera desynced at 20 s; the navigator itself reads the latch with the
    filter's status and lands (FS_VIS_ACTION), announced, far short of the waypoint."""
    from autopilot.control.registry import make_controller
    from autopilot.control.tuning_defaults import default_gains
    from autopilot.geodesy import JEZERO_HOME, Home
    from autopilot.hil_link import build_core
    from sitl import params as P
    from sitl.plant import Plant
    from sitl.runner import InProcessRunner
    from sitl.sensors import SensorParams, SensorSuite

    home = Home(*JEZERO_HOME)
    v, e = P.preset("ingenuity")
    plant = Plant(v, e)
    model = HoverModel.load("ingenuity")
    core = build_core(model, make_controller("nonlinear", model, default_gains("nonlinear", "ingenuity")), None,
                      "ekf")
    nav = Navigator(core, NavParams(), home)
    lat, lon, _ = home.to_geodetic(40.0, 0.0, -8.0)
    items = [MissionItem(seq=0, frame=3, command=22, z=8.0),
             MissionItem(seq=1, frame=3, command=16, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=8.0),
             MissionItem(seq=2, frame=3, command=21)]
    g = _ArmWhenReady(nav, items)
    core.guidance = g
    sensors = SensorSuite(SensorParams(cam_desync_at_s=20.0), 0, v)
    log = InProcessRunner(v, e, core, seed=0, sensors=sensors).run(plant.resting_state(), 45.0, on_ground=True)
    assert log.stable, log.reason
    tc = core.estimator.status.time_checks
    assert tc.fault and tc.fault_reason == "imu_mismatch" and 20.0 < tc.fault_t_us * 1e-6 < 28.0
    said = [(t, x) for t, x in g.texts if "desync" in x]
    assert said[0][1] == CAUSE and said[0][0] - tc.fault_t_us * 1e-6 <= 0.1 + 1e-9
    land = [t for t, m in g.modes if m == Mode.LAND]
    assert land and land[0] == said[0][0]
    assert not nav.armed and "Landed: touchdown detected, disarming" in [x for _, x in g.texts]
    x_end = log.state[-1, 0:2]
    x_det = log.state[int(np.searchsorted(log.t, tc.fault_t_us * 1e-6)), 0:2]
    print(f"\nmission on the filter: armed {g.armed_at:.2f} s, latched {tc.fault_t_us * 1e-6:.2f} s, LAND "
          f"{land[0]:.2f} s, landed {float(np.hypot(*(x_end - x_det))):.2f} m from the point of detection at "
          f"{x_end[0]:.1f} m north (waypoint 40 m)")
    # braking from 2 m/s at WPNAV_ACCEL_Z (0.5 m/s^2) takes 4 m: measured 4.62 m, at 22.4 m north
    assert float(np.hypot(*(x_end - x_det))) < 6.0 and x_end[0] < 40.0 - 10.0


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_mars_sitl_mission_over_mavlink_lands_when_the_camera_desyncs(tmp_path):
    """The product end to end: ``mars-sitl`` (the sitl and autopilot processes, on the filter) with the camera
    desynced at DESYNC s of simulation time, a pymavlink ground station uploading take-off to 8 m, a waypoint
    40 m north and a landing, arming shortly before the desync; the GCS sees the failsafe's STATUSTEXT and LAND,
    then landed and disarmed, short of the waypoint (the flight record's truth)."""
    from e2e_helpers import Gcs, Sitl, Truth, landed_and_disarmed, mav, square_mission

    desync = 100.0
    with Sitl(tmp_path, feedback="ekf", extra=["--set", f"cam_desync_at_s={desync}"]) as sitl, \
            Gcs(sitl.port) as g:
        assert g.connect(60) == sitl.sysid
        home = g.home()
        rows = square_mission(home, takeoff_m=8.0, points=[(40.0, 0.0, 8.0)], hold_s=0.0)
        assert g.upload(rows) == mav.MAV_MISSION_ACCEPTED
        g.wait(lambda: g.t_sim >= desync - 10.0, 300, "simulation time near the desync")  # idle on the ground
        ack = g.arm()
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
        ack = g.set_mode(3)                                                  # AUTO
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
        airborne = [False]
        g.wait(lambda: landed_and_disarmed(g, airborne), 300, "landed and disarmed")
        g.pump(0.5)
    said = [(t, x) for _, t, x in g.seen.statustext if "vision/IMU desync" in x]
    assert said, g.texts()
    assert 9 in g.seen.modes                                                 # LAND (ArduCopter 9)
    truth = Truth.load(sitl.tlog)
    end = truth.final()
    print(f"\nmars-sitl mission: desync at {desync:g} s, failsafe announced at {said[0][0]:.2f} s: "
          f"{said[0][1]!r}; landed at {end[0]:.1f} m north, {end[1]:.1f} m east (waypoint 40 m north)")
    assert desync < said[0][0] < desync + 10.0
    assert truth.max_height() > 5.0 and end[0] < 40.0 - 10.0
