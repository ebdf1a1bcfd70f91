"""Real ground-station clients against the GCS endpoint and the fake navigator: MAVSDK-Python 4.x in process
and MAVProxy fed on standard input each upload a mission, arm and switch to AUTO.  The endpoint is serviced
in a background thread at about real time (2 ms of simulation per 2 ms of wall time)."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from test_gcs_endpoint_harness import FakeNav, gcs_store

from autopilot.gcs import GcsEndpoint
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.vehicle_api import Mode

HOME = Home(*JEZERO_HOME)
OFFSETS = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serviced:
    """An endpoint serviced from a thread until stopped."""

    def __init__(self, nav: FakeNav, port: int, store=None):
        self.nav = nav
        self.ep = GcsEndpoint(nav, store if store is not None else gcs_store(), out=f"udp:127.0.0.1:{port}")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.error: BaseException | None = None

    def _run(self) -> None:
        t = 0
        try:
            while not self._stop.is_set():
                t += 2000
                self.ep.service(t)
                time.sleep(0.002)
        except BaseException as exc:          # surfaced by the test
            self.error = exc

    def __enter__(self) -> Serviced:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.ep.close()
        assert self.error is None, self.error


def mavsdk_square(MissionItem) -> list:
    """The OFFSETS square, 5 m up, as MAVSDK 4.x ``MissionItem`` s (the class passed in: mavsdk is optional)."""
    items = []
    for n, e in OFFSETS:
        lat, lon, _ = HOME.to_geodetic(n, e, 0.0)
        items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=5.0,
                                 speed_m_s=1.0, is_fly_through=False, acceptance_radius_m=0.5))
    return items


def wait_for(pred, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def test_mavsdk_uploads_arms_and_starts_the_mission():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan

    port = free_port()
    nav = FakeNav()
    with Serviced(nav, port):
        drone = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            assert drone.add_any_connection(f"udpin://127.0.0.1:{port}") == mavsdk.ConnectionResult.SUCCESS
            system = drone.first_autopilot(timeout_s=10.0)
            assert system is not None
            assert wait_for(system.is_connected, 10.0)
            mission = Mission(system)
            mission.upload_mission(MissionPlan(mavsdk_square(MissionItem)))
            Action(system).arm()
            mission.start_mission()
            assert wait_for(lambda: nav.mode == Mode.AUTO, 5.0)
            assert wait_for(lambda: nav.link_calls != [], 5.0)      # MAVSDK's GCS heartbeats (1 Hz)
        finally:
            drone.destroy() if hasattr(drone, "destroy") else None
    got = nav.missions[0]
    wps = [i for i in got if i.command == 16]
    assert len(wps) == 4                                  # MAVSDK: NAV_WAYPOINT (+ DO_CHANGE_SPEED) per item
    assert {i.command for i in got} <= {16, 178}
    lat, lon, _ = HOME.to_geodetic(10.0, 10.0, 0.0)
    assert abs(wps[2].x - round(lat * 1e7)) <= 1 and abs(wps[2].y - round(lon * 1e7)) <= 1
    assert wps[2].z == pytest.approx(5.0) and wps[2].param2 == pytest.approx(0.5)
    assert nav.armed and ("arm", False) in nav.calls
    assert nav.link_calls[:1] == [False]                  # MAVSDK's GCS heartbeats brought the link up


def _mavproxy() -> str | None:
    exe = Path(sys.executable).with_name("mavproxy.py")
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


def test_mavproxy_wp_load_arm_and_mode_auto(tmp_path):
    exe = _mavproxy()
    if exe is None:
        pytest.skip("mavproxy.py not installed")
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME.lat_deg:.8f}\t{HOME.lon_deg:.8f}\t{HOME.alt_m:.2f}\t1",
             f"1\t0\t3\t22\t0\t0\t0\t0\t{HOME.lat_deg:.8f}\t{HOME.lon_deg:.8f}\t5.00\t1"]
    for k, (n, e) in enumerate(OFFSETS, start=2):
        lat, lon, _ = HOME.to_geodetic(n, e, 0.0)
        lines.append(f"{k}\t0\t3\t16\t0\t0.5\t0\t0\t{lat:.8f}\t{lon:.8f}\t5.00\t1")
    lines.append(f"{len(OFFSETS) + 2}\t0\t3\t21\t0\t0\t0\t0\t{HOME.lat_deg:.8f}\t{HOME.lon_deg:.8f}\t0.00\t1")
    mission_file = tmp_path / "m.txt"
    mission_file.write_text("\n".join(lines) + "\n")
    port = free_port()
    nav = FakeNav()
    with Serviced(nav, port):
        proc = subprocess.Popen(
            [sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--cmd=set param_ftp 0", "--no-state"],
            cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        output: list[str] = []
        reader = threading.Thread(target=lambda: output.extend(iter(proc.stdout.readline, "")), daemon=True)
        reader.start()

        def say(cmd: str) -> None:
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        def printed(text: str) -> bool:
            return any(text in line for line in list(output))

        try:
            assert wait_for(lambda: printed("online system 1"), 30.0), "MAVProxy never saw the vehicle"
            say(f"wp load {mission_file}")
            assert wait_for(lambda: len(nav.missions[0]) == len(lines) - 1, 20.0), "mission not uploaded"
            assert wait_for(lambda: printed("Got MISSION_ACK: TYPE_MISSION: ACCEPTED"), 5.0)
            say("arm throttle")
            assert wait_for(lambda: nav.armed, 10.0)
            say("mode AUTO")
            assert wait_for(lambda: nav.mode == Mode.AUTO, 10.0)
            # MAVProxy shows the mode from our next HEARTBEAT (custom mode 3 = AUTO for a COAXIAL)
            assert wait_for(lambda: printed("Mode AUTO") or printed("AUTO>"), 5.0)
            # MAVProxy's GCS heartbeats (1 Hz of wall time) bring the link up: wait for one, while it runs
            assert wait_for(lambda: nav.link_calls[:1] == [False], 5.0), nav.link_calls
        finally:
            try:
                proc.communicate(timeout=10)     # end of input makes MAVProxy exit
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
            reader.join(5.0)
    items = nav.missions[0]
    assert [i.command for i in items] == [16, 22, 16, 16, 16, 16, 21]
    lat, lon, _ = HOME.to_geodetic(10.0, 0.0, 0.0)
    assert abs(items[3].x - round(lat * 1e7)) <= 1 and abs(items[3].y - round(lon * 1e7)) <= 1
    assert items[3].param2 == pytest.approx(0.5) and items[3].z == pytest.approx(5.0)
    assert ("set_mode", Mode.AUTO) in nav.calls
    assert printed("Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
