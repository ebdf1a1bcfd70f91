"""Camera time checks (``autopilot.estimation.timecheck.CameraTimeCheck``) on hand-made stamp streams.

The latency test must be two-sided: a stamp shifted *forward* (the frame claims a later capture than it had:
latency shorter) is as wrong as one shifted back (Flight 6: latency longer), and must latch as fast.  The
streams lose one frame where the shift starts, so the sequence test sees whole-frame steps only (a gap of
one frame backward, of two frames forward: both legitimate) and the latency test alone has to catch it.
"""

from __future__ import annotations

import pytest

from autopilot.estimation import EkfParams
from autopilot.estimation.timecheck import CameraTimeCheck

P = EkfParams()
T_US = int(round(P.frame_period * 1e6))       # 34 000 us
LAT_US = T_US                                  # the pipeline delivers one frame period after capture
GOOD, LOST = 40, 40                            # 40 good frames, then frame 40 is lost


def _stream(shift_frames: float):
    """(stamp, arrival) per delivered frame: frames 0..GOOD-1 stamped right, frame LOST lost, every later
    frame stamped ``shift_frames`` periods off its capture time (+ forward, - back)."""
    out = []
    for k in range(GOOD + 12):
        if k == LOST:
            continue
        cap = k * T_US
        off = int(round(shift_frames * T_US)) if k > LOST else 0
        out.append((k, cap + off, cap + LAT_US))
    return out


def _latch(shift_frames: float):
    tc = CameraTimeCheck(P)
    accepted = []
    for k, stamp, arrival in _stream(shift_frames):
        accepted.append(tc.on_arrival(stamp, arrival))
        if tc.fault:
            return tc, k, accepted
    return tc, None, accepted


@pytest.mark.parametrize("shift", [1.0, -1.0])
def test_a_one_frame_stamp_shift_latches_the_latency_check_either_way(shift):
    tc, k, accepted = _latch(shift)
    assert tc.fault and tc.fault_reason == "latency"
    # the first shifted frame is LOST + 1; tchk_lat_n of them in a row latch
    assert k == LOST + int(P.tchk_lat_n)
    assert tc.fault_t_us == k * T_US + LAT_US
    assert all(accepted[:GOOD]) and not any(accepted[GOOD:])
    assert tc.dup == tc.out_of_order == tc.period == 0          # the sequence test saw whole frames only
    assert tc.gaps == (0 if shift < 0 else 2)     # back: the lost frame hidden (Flight 6); forward: 3 T, 2 gaps
    assert tc.latency == int(P.tchk_lat_n)


def test_forward_and_backward_shifts_latch_at_the_same_frame():
    fwd, bwd = _latch(1.0), _latch(-1.0)
    assert fwd[1] == bwd[1] and fwd[0].fault_t_us == bwd[0].fault_t_us


@pytest.mark.parametrize("shift", [0.2, -0.2])
def test_a_shift_inside_the_tolerance_passes_both_ways(shift):
    assert abs(shift) < P.tchk_lat_tol
    tc, k, accepted = _latch(shift)
    assert k is None and not tc.fault and all(accepted)
    assert tc.latency == 0


def test_a_latched_fault_rejects_everything_until_reset():
    tc, k, _ = _latch(1.0)
    assert tc.fault
    n = tc.failures
    assert not tc.on_arrival((k + 1) * T_US, (k + 1) * T_US + LAT_US)     # even a right stamp now
    assert tc.failures == n + 1 and tc.fault_reason == "latency"


def _feed(tc, stamps_arrivals):
    return [tc.on_arrival(s, a) for s, a in stamps_arrivals]


def test_sequence_whole_frames_only_and_a_garbled_stamp_does_not_move_the_references():
    tc = CameraTimeCheck(P)
    good = [(k * T_US, k * T_US + LAT_US) for k in range(10)]
    assert all(_feed(tc, good))
    # 1.5 frames after the last good one: not a whole number of frames -> refused, counted as a period error
    assert not tc.on_arrival(9 * T_US + T_US * 3 // 2, 10 * T_US + LAT_US)
    assert tc.period == 1 and not tc.fault
    # the references stayed on the last good stamp: the right next frame is accepted (step 1 frame, same latency)
    assert tc.on_arrival(10 * T_US, 10 * T_US + LAT_US) and tc.latency == 0 and tc.out_of_order == 0
    # two frames later (one lost): a legitimate gap
    assert tc.on_arrival(12 * T_US, 12 * T_US + LAT_US) and tc.gaps == 1


def test_sequence_fault_latches_at_the_max_reject_th_failure():
    tc = CameraTimeCheck(P)
    assert all(_feed(tc, [(k * T_US, k * T_US + LAT_US) for k in range(10)]))
    n = int(P.tchk_max_reject)
    for i in range(n):                        # the same stamp again and again (a frozen stamp)
        assert not tc.on_arrival(9 * T_US, (10 + i) * T_US + LAT_US)
        assert tc.fault == (i == n - 1), i
    assert tc.fault_reason == "sequence" and tc.dup == n


def test_the_latency_reference_follows_slow_changes_within_the_tolerance():
    """Two latency steps of 0.3 frames each (each inside the 0.4-frame tolerance, together outside it): the
    reference follows the first before the second comes, so neither is a fault."""
    tc = CameraTimeCheck(P)
    step = int(0.3 * T_US)
    k = 0
    for lat in (LAT_US, LAT_US + step, LAT_US + 2 * step):
        for _ in range(150):
            assert tc.on_arrival(k * T_US, k * T_US + lat), (k, lat)
            k += 1
        assert tc.lat_ref * 1e6 == pytest.approx(lat, abs=0.01 * T_US)
    assert not tc.fault and tc.latency == 0


def _fusion_window(scales, n=40, seed=3):
    """IMU-consistency residuals (rows: interval shifted -1, 0, +1 frame) of ``scales`` sigma."""
    import numpy as np

    rng = np.random.default_rng(seed)
    tc = CameraTimeCheck(P)
    for i in range(n):
        r = np.array([s * rng.standard_normal(3) for s in scales])
        if not tc.on_fusion(r, i * T_US):
            return tc, i
    return tc, None


def test_the_imu_consistency_test_latches_when_a_shifted_interval_explains_the_frames_better():
    # the claimed stamps 2 sigma off, the stamps shifted one frame later fit, one frame earlier worse still
    tc, i = _fusion_window((3.0, 2.0, 0.05))
    assert tc.fault_reason == "imu_mismatch" and i is not None and i >= int(P.tchk_window) - 1
    assert tc.llr > P.tchk_llr
    # the claimed stamps fit best: no fault however long
    tc, i = _fusion_window((2.0, 0.05, 2.0), n=200)
    assert i is None and not tc.fault and tc.llr < 0.0
