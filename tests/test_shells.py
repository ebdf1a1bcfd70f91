"""Same seed, same flight: the in-process shell and the two-process lockstep shell (sitl + autopilot
processes over the HIL link) fly bit-identical trajectories, with truth feedback and with the navigation
filter on the sensors; another seed gives another flight.

A short flight (the take-off of ``complex-gust``, turbulence on) keeps this fast; the lockstep runs go in
parallel (each is two processes of its own, on a free instance)."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from sitl.scenarios.run import run_scenario

SETS = ["turbulence_intensity=0.5"]
DURATION = 6.0          # s: on the ground, then the take-off (the climb starts at 2 s)


def _fly(feedback, shell, seed=0):
    return run_scenario("complex-gust", "nonlinear", seed=seed, sets=SETS, feedback=feedback, shell=shell,
                        duration=DURATION)


@pytest.fixture(scope="module")
def flights():
    with ThreadPoolExecutor(2) as pool:
        lock = {fb: pool.submit(_fly, fb, "lockstep") for fb in ("truth", "ekf")}
        inproc = {fb: _fly(fb, "inprocess") for fb in ("truth", "ekf")}
        other = _fly("truth", "inprocess", seed=1)
        return inproc, {fb: f.result() for fb, f in lock.items()}, other


@pytest.mark.parametrize("feedback", ["truth", "ekf"])
def test_same_seed_same_flight_bit_for_bit(flights, feedback):
    inproc, lock, _ = flights
    a, b = inproc[feedback], lock[feedback]
    la, lb = a["_log"], b["_log"]
    assert la.state.shape == lb.state.shape == (int(DURATION * 500) + 1, la.state.shape[1])
    assert la.state[:, 2].min() < la.state[0, 2] - 1.0           # it did take off
    assert np.array_equal(la.state, lb.state)                    # every state variable, every tick
    assert np.array_equal(la.u, lb.u) and np.array_equal(la.ref, lb.ref)
    assert np.array_equal(la.saturated, lb.saturated)
    assert np.array_equal(la.est, lb.est, equal_nan=True)
    # (the filter-consistency figures need the filter's record, kept in process only: est_heading_sigma_deg,
    # est_heading_max_sigmas, est_nees, est_nis, est_resets; see sitl/scenarios/run.py nav_figures)
    nav = {"est_heading_sigma_deg", "est_heading_max_sigmas", "est_nees", "est_nis", "est_resets"}
    skip = {"_log", "wall_time_s", "shell", "link", "instance", "startup"} | nav     # startup: lockstep only
    if feedback == "ekf":
        assert nav <= set(a)
    assert {k: v for k, v in a.items() if k not in skip} == {k: v for k, v in b.items() if k not in skip}
    if feedback == "ekf":
        assert "est_vel_rms_mps" in b and "innovation_rejects" in b
    link = b["link"]
    for side in ("sitl", "autopilot"):
        assert link[side]["bad_crc"] == 0 and link[side]["garbage_bytes"] == 0
    assert link["autopilot"]["ticks"] == len(lb.t)


def test_another_seed_another_flight(flights):
    inproc, _, other = flights
    la, lo = inproc["truth"]["_log"], other["_log"]
    assert la.state.shape == lo.state.shape
    diff = np.abs(la.state[:, 0:3] - lo.state[:, 0:3]).max()
    assert diff > 1e-4          # turbulence drawn from another seed moves the vehicle differently


def test_compiled_trajectory_guidance_is_the_trajectory_bit_for_bit():
    """The core evaluates a scenario's Trajectory with a kernel; its setpoints are Trajectory.__call__'s
    exactly (at every control instant and at every segment boundary), and it says 'landing' when due."""
    from autopilot.core import TrajectoryGuidance
    from sitl.scenarios import NAMES, build

    for name in NAMES:
        sc = build(name, -0.3)
        g = TrajectoryGuidance(sc.trajectory, sc.land_at)
        assert g._tables is not None
        edges = [t for s in sc.trajectory.segments for t in (s.t0, s.t1, np.nextafter(s.t1, 0.0))]
        for t in [*np.arange(0.0, sc.duration + 1.0, 0.01).tolist(), *edges, -1.0]:
            a, b = sc.trajectory(t), g.setpoint(t)
            assert a.yaw == b.yaw
            for f in ("position", "velocity", "acceleration"):
                assert np.array_equal(getattr(a, f), getattr(b, f)), (name, t, f)
        if sc.land_at is not None:
            assert not g.update(sc.land_at - 1.002, None, False).landing
            assert g.update(sc.land_at - 1.0, None, False).landing
