"""GCS link loss end to end (issue 8): judged by the vehicle's endpoint on WALL-clock time, acted on by the
navigator on simulation time.

Design (``autopilot/gcs/endpoint.py``): ground stations send HEARTBEAT at 1 Hz of wall time whatever the
simulation speed, so the endpoint times GCS silence with ``time.monotonic`` against GCS_TIMEOUT (wall s); at
``--speedup 0`` the simulation runs many times faster than the heartbeats, and a simulation-time timeout
would fire between two perfectly regular heartbeats.  FS_GCS_ENABLE (default 3) says what the navigator does:
in GUIDED it returns to launch (1: land), in AUTO it carries on with the mission.

- ``--speedup 0``, GUIDED: a healthy GCS (1 Hz wall heartbeats) keeps the vehicle flying for many timeouts'
  worth of simulation time with no loss announced; the heartbeats stop -> after GCS_TIMEOUT wall s a
  STATUSTEXT names the cause, the vehicle returns, lands and disarms at home.
- ``--speedup 0``, AUTO: heartbeats stop during the mission -> "continuing mission", every waypoint reached.
- ``--speedup 1``, GUIDED with FS_GCS_ENABLE 1 (land) and GCS_TIMEOUT 2.5 s, kept short: the loss is announced
  2.5 wall seconds after the last heartbeat and the vehicle lands.

GCS_TIMEOUT must leave room for the heartbeats' own jitter: with 1 Hz heartbeats a 1 s timeout fires between
two of them whenever one is late (the tests use 2.5 s; the default is 5 s, as ArduPilot's FS_GCS_TIMEOUT).
"""

from __future__ import annotations

import math

import pytest
from e2e_helpers import (
    Gcs,
    Sitl,
    Truth,
    assert_mission_flown,
    horiz,
    landed_and_disarmed,
    mav,
    square_mission,
)

from gcs_tools import geo

pytestmark = pytest.mark.timeout(300)
GUIDED, AUTO, RTL, LAND = 4, 3, 6, 9
LOST = "GCS link lost"


def guided_takeoff(g: Gcs, height: float) -> None:
    ack = g.set_mode(GUIDED)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
    ack = g.arm()
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
    ack = g.command(mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, height)
    assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
    try:
        g.wait(lambda: -g.ned[2] > height - 0.3, 120, f"climbing to {height} m")
    except AssertionError as exc:
        raise AssertionError(f"{exc}; vehicle said {g.texts()}") from None


def lost_texts(g: Gcs) -> list[tuple[float, float, str]]:
    return [s for s in g.seen.statustext if LOST in s[2]]


def max_gap(xs: list[float]) -> float:
    return max((b - a for a, b in zip(xs, xs[1:], strict=False)), default=0.0)


def test_guided_link_loss_at_speedup_0_returns_and_lands(tmp_path):
    timeout_s = 2.5
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        g.connect(60)
        assert g.param_set("GCS_TIMEOUT", timeout_s) == pytest.approx(timeout_s)
        assert g.param_set("FS_GCS_ENABLE", 3) == 3
        guided_takeoff(g, 3.0)
        # a healthy ground station: 1 Hz wall-clock heartbeats for several timeouts of wall time
        g.pump(2 * timeout_s + 1.0)
        assert not lost_texts(g), g.texts()
        assert g.mode == GUIDED and g.armed
        healthy_sim_gap = max_gap(g.hb_sim[-4:])
        # the ground station falls silent
        g.heartbeats = False
        t_last_hb, sim_last_hb = g.hb_sent[-1], g.hb_sim[-1]
        g.wait(lambda: bool(lost_texts(g)), 10 * timeout_s, "the link-loss STATUSTEXT")
        wall_lost, sim_lost, text = lost_texts(g)[0]
        g.wait(lambda: g.mode == RTL, 10, "RTL")
        airborne = [True]
        g.wait(lambda: landed_and_disarmed(g, airborne), 180, "landed and disarmed after the return")
        g.pump(0.5)
        final = g.ned
    texts = g.texts()
    waited = wall_lost - t_last_hb
    print(f"link loss s0: announced {waited:.2f} s wall / {sim_lost - sim_last_hb:.2f} s sim after the last "
          f"heartbeat (GCS_TIMEOUT {timeout_s} s); healthy heartbeats were {healthy_sim_gap:.2f} s sim apart")
    assert timeout_s - 0.05 <= waited < timeout_s + 1.5, f"announced {waited:.2f} s after the last heartbeat"
    assert "no GCS heartbeat" in text
    assert any("Failsafe: GCS link lost: returning to launch" in t for t in texts), texts
    truth = Truth.load(sitl.tlog)
    assert horiz(truth.final(), (0.0, 0.0)) < 0.5, f"touchdown {truth.final()} is not home"
    assert horiz(final, (0.0, 0.0)) < 0.5
    assert not g.armed


@pytest.mark.slow        # a whole mission; the same fact is checked in CI by test_e2e_bad_input's flight
def test_auto_carries_on_when_the_link_is_lost_at_speedup_0(tmp_path):
    timeout_s = 2.5
    points = [(3.0, 0.0, 3.0), (3.0, 3.0, 3.0), (0.0, 0.0, 3.0)]
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        g.connect(60)
        assert g.param_set("GCS_TIMEOUT", timeout_s) == pytest.approx(timeout_s)
        home = g.home()
        rows = square_mission(home, points=points)
        targets = {seq: geo.latlon_to_offset(home, r[6] * 1e-7, r[7] * 1e-7) for seq, r in enumerate(rows)
                   if r[1] == mav.MAV_CMD_NAV_WAYPOINT}
        assert g.upload(rows) == mav.MAV_MISSION_ACCEPTED
        assert g.arm().result == mav.MAV_RESULT_ACCEPTED
        assert g.set_mode(AUTO).result == mav.MAV_RESULT_ACCEPTED
        first = min(targets)
        g.wait(lambda: any(s == first for s, _, _ in g.seen.reached), 120, f"waypoint {first}")
        assert not lost_texts(g), g.texts()
        g.heartbeats = False                 # silent from the first waypoint on
        g.wait(lambda: bool(lost_texts(g)), 10, "the link-loss STATUSTEXT")
        airborne = [True]
        g.wait(lambda: landed_and_disarmed(g, airborne), 180, "the mission flown to its end")
        g.pump(0.5)
        final = g.ned
    texts = g.texts()
    assert any("Failsafe: GCS link lost: continuing mission" in t for t in texts), texts
    assert RTL not in g.seen.modes and g.seen.modes[-1] == AUTO, g.seen.modes
    assert_mission_flown(g.seen.reached, targets, Truth.load(sitl.tlog), "AUTO without a link", final)


@pytest.mark.slow        # ~25 s of real time flown; CI: the endpoint's fake-clock tests at both speedups
def test_guided_link_loss_at_speedup_1_lands(tmp_path):
    timeout_s = 2.5
    with Sitl(tmp_path, speedup=1.0) as sitl, Gcs(sitl.port) as g:
        g.connect(60)
        assert g.param_set("GCS_TIMEOUT", timeout_s) == pytest.approx(timeout_s)
        assert g.param_set("FS_GCS_ENABLE", 1) == 1          # land where it is
        guided_takeoff(g, 1.5)
        g.pump(2 * timeout_s)                                 # healthy at real time too
        assert not lost_texts(g), g.texts()
        g.heartbeats = False
        t_last_hb, sim_last_hb = g.hb_sent[-1], g.hb_sim[-1]
        g.wait(lambda: bool(lost_texts(g)), 10, "the link-loss STATUSTEXT")
        wall_lost, sim_lost, _ = lost_texts(g)[0]
        g.wait(lambda: g.mode == LAND, 5, "LAND")
        airborne = [True]
        g.wait(lambda: landed_and_disarmed(g, airborne), 30, "landed and disarmed")
    waited = wall_lost - t_last_hb
    print(f"link loss s1: announced {waited:.2f} s wall / {sim_lost - sim_last_hb:.2f} s sim after the last "
          f"heartbeat (GCS_TIMEOUT {timeout_s} s)")
    assert timeout_s - 0.05 <= waited < timeout_s + 1.0
    assert any("Failsafe: GCS link lost: landing" in t for t in g.texts()), g.texts()
    assert not g.armed
