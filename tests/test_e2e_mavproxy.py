"""End to end with MAVProxy fed on standard input (issue 8): ``mars-sitl --speedup 0 --out udp:127.0.0.1:PORT``,
``mavproxy.py --master=udpin:127.0.0.1:PORT`` with its interactive shell reading a pipe (``--non-interactive``
and ``--daemon`` stop MAVProxy reading standard input at all, so the default shell is used, without console or
map modules) and the three commands a user types: ``wp load FILE`` (QGC WPL 110: home, take-off, 4 waypoints,
land), ``arm throttle``, ``mode AUTO``.

MAVProxy forwards everything the vehicle sends to ``--out=udp:127.0.0.1:PORT+1``, where the test listens
passively (no heartbeats, no commands: MAVProxy alone flies the vehicle) to record MISSION_ITEM_REACHED,
LOCAL_POSITION_NED, landed state and the armed bit (and the STATUSTEXTs: a healthy MAVProxy must never be judged lost).  Pass rule: ``e2e_helpers.assert_mission_flown``
(every waypoint within 0.5 m horizontally by the flight record's truth, touchdown within 0.5 m of the last
waypoint) and disarmed on the ground.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
from e2e_helpers import (
    Gcs,
    Sitl,
    Truth,
    assert_mission_flown,
    landed_and_disarmed,
    mav,
    mavproxy_exe,
    wpl_mission,
)

pytestmark = pytest.mark.timeout(300)


def test_mavproxy_on_stdin_flies_the_mission(tmp_path):
    exe = mavproxy_exe()
    if exe is None:
        pytest.fail("mavproxy.py is not installed (a test dependency: pip install -e '.[test]')")
    wall0 = time.monotonic()
    output: list[str] = []
    with Sitl(tmp_path) as sitl, Gcs(sitl.port + 1) as obs:
        obs.heartbeats = False                      # a passive listener: MAVProxy is the only GCS
        proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpin:127.0.0.1:{sitl.port}", f"--out=udp:127.0.0.1:{sitl.port + 1}",
             "--cmd=set param_ftp 0", "--no-state"],
            cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        reader = threading.Thread(target=lambda: output.extend(iter(proc.stdout.readline, "")), daemon=True)
        reader.start()

        def say(cmd: str) -> None:
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        def printed(text: str) -> bool:
            return any(text in line for line in list(output))

        try:
            assert obs.connect(60) == sitl.sysid, "no vehicle heartbeat forwarded by MAVProxy"
            obs.wait(lambda: printed(f"online system {sitl.sysid}"), 30, "MAVProxy to see the vehicle")
            hp = obs.recv(("HOME_POSITION",), 30)
            assert hp is not None, "no HOME_POSITION"
            home = (hp.latitude * 1e-7, hp.longitude * 1e-7, hp.altitude * 1e-3)
            text, targets = wpl_mission(home)
            (tmp_path / "square.txt").write_text(text)
            say(f"wp load {tmp_path / 'square.txt'}")
            obs.wait(lambda: printed("Got MISSION_ACK: TYPE_MISSION: ACCEPTED"), 30, "MAVProxy's mission upload")
            say("arm throttle")
            obs.wait(lambda: obs.armed, 20, "armed by MAVProxy")
            say("mode AUTO")
            airborne = [False]
            obs.wait(lambda: landed_and_disarmed(obs, airborne), 240, "landed and disarmed")
            obs.pump(0.5)
            final_tm = obs.ned
        finally:
            try:
                proc.communicate(timeout=15)     # end of input makes MAVProxy exit (status 1 even on success)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
            reader.join(5.0)
    log = "".join(output[-40:])
    assert printed("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED"), log
    assert printed("AUTO"), log                      # MAVProxy shows the vehicle's mode (custom 3 for a COAXIAL)
    # MAVProxy is a healthy GCS (1 Hz wall-clock heartbeats): the vehicle never judged the link lost
    assert not [t for t in obs.texts() if "GCS link lost" in t], obs.texts()
    truth = Truth.load(sitl.tlog)
    report = assert_mission_flown(obs.seen.reached, targets, truth, "MAVProxy", final_tm)
    assert not obs.armed and obs.landed_state == mav.MAV_LANDED_STATE_ON_GROUND
    print(f"MAVProxy e2e: errors (seq, telemetry m, truth m) {[(s, round(a, 3), round(b, 3)) for s, a, b in report]}; "
          f"wall {time.monotonic() - wall0:.1f} s")
