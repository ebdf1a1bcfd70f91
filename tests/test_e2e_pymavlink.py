"""End to end with a pymavlink script (issue 8): ``mars-sitl --speedup 0 --out udp:127.0.0.1:PORT`` and a GCS on
``udpin:127.0.0.1:PORT`` that uploads take-off + 4 waypoints + land with the mission protocol (MISSION_COUNT /
MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK), arms (COMMAND_LONG 400), sets AUTO (DO_SET_MODE), follows
MISSION_ITEM_REACHED and LOCAL_POSITION_NED and waits for landed (EXTENDED_SYS_STATE) and disarmed (HEARTBEAT).

Pass: every waypoint reached within 0.5 m horizontally (telemetry at the MISSION_ITEM_REACHED, and the flight
record's ODOMETRY truth at that simulation time), touchdown within 0.5 m of the last waypoint (truth), disarmed.
"""

from __future__ import annotations

import time

import pytest
from e2e_helpers import (
    TOL_M,
    Gcs,
    Sitl,
    Truth,
    horiz,
    landed_and_disarmed,
    mav,
    sim_reach_report,
    square_mission,
)

from gcs_tools import geo

pytestmark = pytest.mark.timeout(300)
AUTO = 3


def test_pymavlink_script_flies_the_mission(tmp_path):
    wall0 = time.monotonic()
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        assert g.connect(60) == sitl.sysid
        hb = g.last["HEARTBEAT"]
        assert hb.type == mav.MAV_TYPE_COAXIAL and hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA
        home = g.home()
        rows = square_mission(home)
        assert g.upload(rows) == mav.MAV_MISSION_ACCEPTED
        got = g.download()
        assert [it.command for it in got] == [r[1] for r in rows]
        assert [(it.x, it.y) for it in got[1:-1]] == [(r[6], r[7]) for r in rows[1:-1]]
        targets = {}
        for seq, r in enumerate(rows):
            if r[1] == mav.MAV_CMD_NAV_WAYPOINT:
                targets[seq] = geo.latlon_to_offset(home, r[6] * 1e-7, r[7] * 1e-7)
        ack = g.arm()
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
        ack = g.set_mode(AUTO)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
        t_start = g.t_sim
        airborne = [False]
        g.wait(lambda: landed_and_disarmed(g, airborne), 240, "landed and disarmed")
        g.pump(0.5)
        flight_s = g.t_sim - t_start
        final_tm = g.ned
    truth = Truth.load(sitl.tlog)

    report = sim_reach_report(g.seen.reached, targets, truth)
    assert all(r[1] is not None for r in report), (report, g.texts())
    for seq, err_tm, err_truth in report:
        assert err_tm < TOL_M, f"waypoint {seq}: {err_tm:.3f} m from it (telemetry) at MISSION_ITEM_REACHED"
        assert err_truth < TOL_M, f"waypoint {seq}: {err_truth:.3f} m from it (truth) at MISSION_ITEM_REACHED"
    reached_seqs = [s for s, _, _ in g.seen.reached]
    assert reached_seqs == sorted(reached_seqs) and set(targets) <= set(reached_seqs)
    last = targets[max(targets)]
    assert horiz(final_tm, last) < TOL_M
    assert horiz(truth.final(), last) < TOL_M, f"touchdown {truth.final()} vs last waypoint {last}"
    assert truth.max_height() > 3.0                      # it really flew the 3-4 m legs
    assert not g.armed and g.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    assert 30.0 < flight_s < 200.0
    print(f"pymavlink e2e: flight {flight_s:.1f} s simulated; errors {[(s, round(a, 3), round(b, 3)) for s, a, b in report]}; "
          f"touchdown {horiz(truth.final(), last):.3f} m; wall {time.monotonic() - wall0:.1f} s")
