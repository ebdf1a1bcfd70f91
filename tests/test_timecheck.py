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
