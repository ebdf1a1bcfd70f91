"""End to end with MAVSDK-Python 4.x (issue 8): ``mars-sitl --speedup 0 --out udp:127.0.0.1:PORT`` and the native
``mavsdk`` package (a ctypes binding over its bundled library: no ``mavsdk_server``; the 3.x ``System()`` /
``connect()`` gRPC API is gone from 4.x and lives on as ``mavsdk-grpc``) listening on
``udpin://127.0.0.1:PORT``: ``Mission.upload_mission`` (a take-off item, 4 waypoints, a land item, as
MAVSDK's ``MissionItem.vehicle_action``), ``Action.arm``, ``Mission.start_mission`` (DO_SET_MODE with PX4's
AUTO/MISSION main/sub mode), then ``Mission.is_mission_finished`` and ``Telemetry.armed``.

What the vehicle sent is recorded through MAVSDK's own ``MavlinkDirect`` plugin (MISSION_ITEM_REACHED with
the simulation time of the latest LOCAL_POSITION_NED), so the pass rule is the same as for the other
clients: ``e2e_helpers.assert_mission_flown`` on the flight record's truth, and disarmed on the ground.
"""

from __future__ import annotations

import json
import math
import threading
import time

import pytest
from e2e_helpers import SQUARE, TAKEOFF_M, Sitl, Truth, assert_mission_flown, geo

pytestmark = pytest.mark.timeout(300)
LANDED_ON_GROUND = 1


def wait_for(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < end, f"timed out after {timeout:g} s waiting for {what}"
        time.sleep(0.05)


class Recorder:
    """Every message MAVSDK receives from the vehicle (MavlinkDirect callback thread), reduced to what the
    pass rule needs."""

    def __init__(self, sysid: int):
        self.sysid = sysid
        self.lock = threading.Lock()
        self.t_sim = 0.0
        self.ned = (math.nan,) * 3
        self.reached: list[tuple[int, float, tuple]] = []
        self.home: tuple | None = None
        self.landed_state = 0
        self.base_mode = 0
        self.texts: list[str] = []

    def __call__(self, msg, _user) -> None:
        if msg.system_id != self.sysid:
            return
        f = json.loads(msg.fields_json)
        name = msg.message_name
        with self.lock:
            if "time_boot_ms" in f:
                self.t_sim = f["time_boot_ms"] * 1e-3
            if name == "LOCAL_POSITION_NED":
                self.ned = (f["x"], f["y"], f["z"])
            elif name == "MISSION_ITEM_REACHED":
                self.reached.append((int(f["seq"]), self.t_sim, self.ned))
            elif name == "HOME_POSITION":
                self.home = (f["latitude"] * 1e-7, f["longitude"] * 1e-7, f["altitude"] * 1e-3)
            elif name == "EXTENDED_SYS_STATE":
                self.landed_state = int(f["landed_state"])
            elif name == "HEARTBEAT" and msg.component_id == 1:
                self.base_mode = int(f["base_mode"])
            elif name == "STATUSTEXT":
                self.texts.append(str(f.get("text")))


def test_mavsdk_flies_the_mission(tmp_path):
    mavsdk = pytest.importorskip("mavsdk", minversion="4")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mavlink_direct import MavlinkDirect
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import Telemetry

    wall0 = time.monotonic()
    with Sitl(tmp_path) as sitl:
        drone = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            assert drone.add_any_connection(f"udpin://127.0.0.1:{sitl.port}") == mavsdk.ConnectionResult.SUCCESS
            system = drone.first_autopilot(timeout_s=60.0)
            assert system is not None, "MAVSDK found no autopilot"
            wait_for(system.is_connected, 30, "MAVSDK connected")
            assert system.get_system_id() == sitl.sysid
            rec = Recorder(sitl.sysid)
            direct = MavlinkDirect(system)
            direct.subscribe_message("", rec)
            wait_for(lambda: rec.home is not None, 30, "HOME_POSITION")
            home = rec.home
            items, targets = [], {}
            lat0, lon0 = geo.offset_to_latlon(home, 0.0, 0.0)
            items.append(MissionItem(latitude_deg=lat0, longitude_deg=lon0, relative_altitude_m=TAKEOFF_M,
                                     is_fly_through=False, vehicle_action=MissionItem.VehicleAction.TAKEOFF))
            for n, e, h in SQUARE:
                lat, lon = geo.offset_to_latlon(home, n, e)
                items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=h,
                                         is_fly_through=False, loiter_time_s=1.0, acceptance_radius_m=0.3))
            n, e, h = SQUARE[-1]
            lat, lon = geo.offset_to_latlon(home, n, e)
            # MAVSDK sends a land action as a NAV_WAYPOINT at the item's position and height, then NAV_LAND
            items.append(MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=h,
                                     is_fly_through=False, vehicle_action=MissionItem.VehicleAction.LAND))
            mission = Mission(system)
            mission.upload_mission(MissionPlan(items))
            assert len(mission.download_mission().mission_items) == len(items)
            # MAVSDK numbers what it uploads from 0 (no home entry) and adds items of its own (NAV_DELAY after a
            # loiter time, the land action's waypoint): the targets are the vehicle's own NAV_WAYPOINTs
            raw = _vehicle_items(system)
            assert raw[0].command == 22 and raw[-1].command == 21, [it.command for it in raw]
            for it in raw:
                if it.command == 16:
                    targets[it.seq] = geo.latlon_to_offset(home, it.x * 1e-7, it.y * 1e-7)
            assert len(targets) >= len(SQUARE), [it.command for it in raw]
            for (n, e, _), seq in zip(SQUARE, sorted(targets), strict=False):
                assert math.hypot(targets[seq][0] - n, targets[seq][1] - e) < 0.05
            Action(system).arm()
            mission.start_mission()
            tel = Telemetry(system)
            wait_for(lambda: rec.base_mode & 128, 10, "armed")
            wait_for(lambda: mission.is_mission_finished(), 240, "MAVSDK: mission finished")
            wait_for(lambda: not tel.armed() and rec.landed_state == LANDED_ON_GROUND, 60, "disarmed on the ground")
            time.sleep(0.5)
            with rec.lock:
                reached, final_tm = list(rec.reached), rec.ned
        finally:
            drone.destroy() if hasattr(drone, "destroy") else None
    truth = Truth.load(sitl.tlog)
    report = assert_mission_flown(reached, targets, truth, "MAVSDK", final_tm)
    assert not rec.base_mode & 128
    print(f"MAVSDK e2e: errors (seq, telemetry m, truth m) {[(s, round(a, 3), round(b, 3)) for s, a, b in report]}; "
          f"wall {time.monotonic() - wall0:.1f} s")


def _vehicle_items(system) -> list:
    """The mission as the vehicle stores it (MAVSDK's MissionRaw download)."""
    from mavsdk.plugins.mission_raw import MissionRaw

    return list(MissionRaw(system).download_mission())
