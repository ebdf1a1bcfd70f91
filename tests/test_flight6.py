"""Flight 6 replayed (``flight6`` scenario: Ingenuity's sixth flight scaled, a camera frame lost at 20 s and
every later frame stamped one frame late, ``cam_timestamp_fault_at_s``), closed loop with the filter.

- Time checks off (``EkfParams.tchk_on = 0``, the filter trusts the stamps, as Ingenuity's did): every
  vision update "corrects" phantom errors and the vehicle oscillates in attitude -- body rates several
  times the pre-fault level, tilt excursions well beyond the manoeuvre's -- and nothing notices.
- Time checks on (default): the fault latches within a few frames, the camera is dropped, and the flight
  software lands where it is (brake, descend, touch down) without oscillating.

Both flights are cut at ``T_END`` s (the landing with checks on is over by then; the oscillation without
them is established); the printed tilt excursions are the figures for docs/estimation.md.
"""

from __future__ import annotations

import numpy as np
import pytest
from ekf_flights import fly

from autopilot.estimation.consistency import attitude_split
from sitl.scenarios import FLIGHT6_FAULT_AT_S, NAMES, build

T_END = 45.0
F = FLIGHT6_FAULT_AT_S


@pytest.fixture(scope="module")
def flights():
    return {on: fly("flight6", seed=0, ekf={"tchk_on": float(on)}, duration=T_END) for on in (True, False)}


def test_flight6_is_a_registered_scenario_with_the_camera_fault():
    assert "flight6" in NAMES
    sc = build("flight6", -0.2)
    assert sc.start == "ground" and sc.land_at is not None
    assert sc.env_defaults["cam_timestamp_fault_at_s"] == F


def test_trusting_the_stamps_oscillates(flights):
    f = flights[False]
    tilt = f.tilt_deg()
    before = f.rate_rms(10.0, F)                 # in flight, same manoeuvre class, before the fault
    after = f.rate_rms(F + 2.0, T_END)
    exc = float(tilt[f.window(F, T_END)].max())
    print(f"\nflight6 time checks OFF: max tilt {exc:.1f} deg after the fault "
          f"({float(tilt[f.window(10.0, F)].max()):.1f} before), roll/pitch rate rms {after:.3f} rad/s "
          f"({before:.3f} before)")
    tc = f.statuses[-1].time_checks
    assert not tc.enabled and not tc.fault and tc.failures == 0          # nothing noticed it
    assert f.landing_from_s is None
    assert after > 3.0 * before, (after, before)
    # tilt excursion beyond the manoeuvre's: measured 11.8 deg against 9.0 before the fault (the filter made
    # consistent in issue 13 -- gyro-bias prior from the alignment -- lets the phantom corrections move the
    # biases less: it was > 14 deg before)
    assert exc > 1.2 * float(tilt[f.window(10.0, F)].max()), exc
    # the estimate is corrupted against its own pre-fault figures (issue 13: judged on velocity and tilt, the
    # observable parts; heading is unaided either way).  Measured: velocity error rms 0.054 m/s after the
    # fault against 0.011 before, tilt error max 0.30 deg against 0.14 (with the filter made consistent in
    # issue 13 the whole-flight attitude rms is 0.46 deg, no longer > 1 deg)
    te = np.degrees(attitude_split(f.log.state[:, 3:7], f.log.est[:, 6:10])[0])
    ve = f.est_vel_err()
    w0, w1 = f.window(10.0, F), f.window(F + 2.0, T_END)
    assert np.sqrt(np.mean(ve[w1] ** 2)) > 3.0 * np.sqrt(np.mean(ve[w0] ** 2))
    assert te[w1].max() > 1.5 * te[w0].max()


def test_time_checks_catch_the_fault_and_land_without_oscillating(flights):
    f = flights[True]
    off = flights[False]
    tc = f.statuses[-1].time_checks
    assert tc.enabled and tc.fault and tc.fault_reason in ("latency", "imu_mismatch")
    assert F <= tc.fault_t_us * 1e-6 < F + 0.5                          # within a few frames
    st = f.status_at(F + 1.0)
    assert not st.healthy and "camera_time" in st.reasons
    assert f.landing_from_s is not None and f.landing_from_s < F + 0.7
    assert f.landed                                                     # touched down, latched
    tilt = f.tilt_deg()
    w = f.window(F, T_END)
    exc = float(tilt[w].max())
    rate = f.rate_rms(F, T_END)
    print(f"\nflight6 time checks ON: max tilt {exc:.1f} deg from the fault to the end (landed), roll/pitch "
          f"rate rms {rate:.3f} rad/s; OFF: {float(off.tilt_deg()[off.window(F, T_END)].max()):.1f} deg, "
          f"{off.rate_rms(F, T_END):.3f} rad/s")
    assert exc < 12.0, exc
    assert rate < 0.5 * off.rate_rms(F, T_END), (rate, off.rate_rms(F, T_END))
    # the estimate stays good while it coasts down on the IMU and rangefinder
    pe = f.est_pos_err()
    assert pe[w].max() < 1.5, pe[w].max()
    assert np.abs(f.log.est[w, 2] - f.log.state[w, 2]).max() < 0.1
