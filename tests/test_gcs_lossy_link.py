"""Lossy links: mission upload and download, the parameter list and a parameter set, and commands complete
correctly through a seeded proxy that drops 20 % of the datagrams both ways, duplicates 5 % and delays (so
reorders) by up to 50 ms -- with mars-gcs (gcs_tools.mav), pymavlink (a script doing the spec's retries),
MAVProxy and MAVSDK-Python 4.x, each against the real GCS endpoint serviced at real time with the fake
navigator and the vehicle's parameter table without gains (GCS, navigator, EKF: ~120 parameters)."""

from __future__ import annotations

import math
import time

import pytest
from lossy_proxy import LossyProxy
from mavproxy_driver import MavProxy, mavproxy_exe
from test_gcs_endpoint_clients import HOME, OFFSETS, Serviced, free_port, mavsdk_square, wait_for
from test_gcs_endpoint_harness import FakeNav

from autopilot.gcs.settings import GcsParams
from autopilot.params import ParamStore
from autopilot.vehicle_api import Mode

pytestmark = pytest.mark.timeout(300)
LOSS = 0.2


def lossy_store() -> ParamStore:
    from autopilot.estimation.params import EkfParams
    from autopilot.navigation.params import NavParams

    s = ParamStore()
    s.add_component("gcs", GcsParams())
    s.add_component("nav", NavParams(), prefix="NAV")
    s.add_component("ekf", EkfParams(), prefix="EKF", prefix_mav_names=True)
    return s


class Lossy:
    """Endpoint (fake navigator, serviced at real time) -> proxy -> a ground station listening on ``gcs_port``."""

    def __init__(self, seed: int):
        self.nav = FakeNav()
        self.store = lossy_store()
        self.gcs_port = free_port()
        self.proxy = LossyProxy(self.gcs_port, loss=LOSS, seed=seed)
        self.serviced = Serviced(self.nav, self.proxy.vehicle_port, store=self.store)
        self.ep = self.serviced.ep

    def __enter__(self) -> Lossy:
        self.serviced.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.serviced.__exit__(*exc)
        finally:
            self.proxy.close()
        assert self.proxy.counts["dropped"] > 0.1 * self.proxy.counts["in"]      # the link really was lossy


def mission_items():
    from gcs_tools.missionfile import Item

    items = [Item(0, 16, 0, 1, 1, 0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, HOME.alt_m),
             Item(1, 22, 3, 0, 1, 0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, 5.0)]
    for k, (n, e) in enumerate(OFFSETS, start=2):
        lat, lon, _ = HOME.to_geodetic(n, e, 0.0)
        items.append(Item(k, 16, 3, 0, 1, 0, 0.5, 0, 0, lat, lon, 5.0))
    items.append(Item(len(items), 21, 3, 0, 1, 0, 0, 0, 0, HOME.lat_deg, HOME.lon_deg, 0.0))
    return items


def test_mars_gcs_through_20_percent_loss():
    from gcs_tools.mav import Vehicle

    with Lossy(seed=1) as rig:
        t0 = time.monotonic()
        v = Vehicle(f"udpin:127.0.0.1:{rig.gcs_port}").connect(30.0)
        connect_s = time.monotonic() - t0
        try:
            items = mission_items()
            t0 = time.monotonic()
            v.upload(items)
            upload_s = time.monotonic() - t0
            t1 = time.monotonic()
            got = v.download()
            download_s = time.monotonic() - t1
            t1 = time.monotonic()
            params = v.params()
            params_s = time.monotonic() - t1
            # one exchange fails 36 % of the time here (20 % each way): 12 tries leave 1e-5
            assert v.param_set("SR_NAV_HZ", 3.0, timeout=0.5, tries=12) == pytest.approx(3.0)
            assert v.command(176, 1, 4, timeout=0.5, retries=11).ok      # DO_SET_MODE GUIDED
            assert v.command(400, 1, timeout=0.5, retries=11).ok         # arm
        finally:
            v.close() if hasattr(v, "close") else v.conn.close()
    assert [i.command for i in rig.nav.missions[0]] == [i.command for i in items]
    assert [(i.command, round(i.lat, 6), round(i.lon, 6)) for i in got] == \
        [(i.command, round(i.lat, 6), round(i.lon, 6)) for i in items]
    assert len(params) == len(rig.store) and params["SR_NAV_HZ"] == GcsParams().rate_nav    # read before the set
    assert rig.store.get("SR_NAV_HZ") == 3.0 and rig.nav.mode == Mode.GUIDED and rig.nav.armed
    print(f"mars-gcs through {LOSS:.0%} loss: connect {connect_s:.2f} s, upload of {len(items)} items "
          f"{upload_s:.2f} s, download {download_s:.2f} s, {len(params)} parameters {params_s:.2f} s")


def test_pymavlink_script_with_the_spec_retries():
    """A bare pymavlink client doing what the spec says a GCS does: resend a command with ``confirmation``
    incremented until its COMMAND_ACK comes; re-request a parameter until its PARAM_VALUE comes."""
    from test_gcs_endpoint_harness import M, mavutil

    with Lossy(seed=2) as rig:
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{rig.gcs_port}", source_system=255, source_component=190)
        try:
            assert c.wait_heartbeat(timeout=30) is not None
            for conf in range(10):
                c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, conf, 1, 4, 0, 0, 0, 0, 0)
                ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=1.0)
                if ack is not None and ack.command == M.MAV_CMD_DO_SET_MODE:
                    break
            assert ack is not None and ack.result == 0
            for _ in range(10):
                c.mav.param_set_send(1, 1, b"SR_POS_HZ", 4.0, M.MAV_PARAM_TYPE_REAL32)
                pv = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
                if pv is not None and pv.param_id == "SR_POS_HZ":
                    break
            assert pv is not None and pv.param_value == 4.0
        finally:
            c.close()
    assert rig.nav.mode == Mode.GUIDED and rig.store.get("SR_POS_HZ") == 4.0
    assert sum(1 for c in rig.nav.calls if c == ("set_mode", Mode.GUIDED)) == 1      # retries not re-run


@pytest.mark.slow         # ~25 s
def test_mavproxy_through_20_percent_loss(tmp_path):
    if mavproxy_exe() is None:
        pytest.skip("mavproxy.py not installed")
    lines = ["QGC WPL 110"] + [f"{i.seq}\t{i.current}\t{i.frame}\t{i.command}\t0\t{i.param2}\t0\t0\t"
                               f"{i.lat:.8f}\t{i.lon:.8f}\t{i.alt:.2f}\t1" for i in mission_items()]
    (tmp_path / "m.txt").write_text("\n".join(lines) + "\n")
    with Lossy(seed=3) as rig, MavProxy(rig.gcs_port, tmp_path) as mp:
        assert wait_for(lambda: mp.printed("online system 1"), 60.0), mp.tail(10)
        assert wait_for(lambda: mp.printed(f"Received {len(rig.store)} parameters"), 90.0), mp.tail(10)
        # MAVProxy stops answering requests once it has sent the last item, so when that one is lost the
        # vehicle cancels (old mission kept, never a partial one) and the user loads again, as one would
        for _attempt in range(4):
            n_cancel = mp.count("OPERATION_CANCELLED")
            mp.say("wp load m.txt")
            if wait_for(lambda n=n_cancel: len(rig.nav.missions[0]) == len(lines) - 1
                        or mp.count("OPERATION_CANCELLED") > n, 60.0):
                if len(rig.nav.missions[0]) == len(lines) - 1:
                    break
            assert rig.nav.missions[0] == [], "a partial mission was stored"
        assert len(rig.nav.missions[0]) == len(lines) - 1, mp.tail(20)
        mp.say("param set SR_NAV_HZ 3")
        assert wait_for(lambda: rig.store.get("SR_NAV_HZ") == 3.0, 30.0)
        mp.say("mode GUIDED")
        assert wait_for(lambda: rig.nav.mode == Mode.GUIDED, 30.0)


@pytest.mark.slow         # ~11 s
def test_mavsdk_through_20_percent_loss():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.param import Param

    with Lossy(seed=4) as rig:
        drone = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        try:
            assert drone.add_any_connection(f"udpin://127.0.0.1:{rig.gcs_port}") == mavsdk.ConnectionResult.SUCCESS
            system = drone.first_autopilot(timeout_s=30.0)
            assert system is not None and wait_for(system.is_connected, 30.0)
            items = mavsdk_square(MissionItem)
            mission = Mission(system)
            # MAVSDK waits for the final MISSION_ACK without resending the last item, so a lost final ACK
            # (20 % here) fails its upload with TIMEOUT although the vehicle has the mission: a user retries
            for attempt in range(4):
                try:
                    mission.upload_mission(MissionPlan(items))
                    break
                except Exception as exc:                 # MissionError(TIMEOUT)
                    assert "TIMEOUT" in str(exc) and attempt < 3, exc
            got = mission.download_mission()
            params = Param(system).get_all_params()
            for attempt in range(4):                     # MAVSDK's own command retries are few for 20 % loss
                try:
                    Action(system).arm()
                    break
                except Exception as exc:                 # ActionError(TIMEOUT)
                    assert "TIMEOUT" in str(exc) and attempt < 3, exc
        finally:
            drone.destroy() if hasattr(drone, "destroy") else None
    assert len([i for i in rig.nav.missions[0] if i.command == 16]) == 4
    assert len(got.mission_items) == 4
    assert math.isclose(got.mission_items[2].latitude_deg, HOME.to_geodetic(10.0, 10.0, 0.0)[0], abs_tol=1e-6)
    assert len(params.float_params) + len(params.int_params) == len(rig.store)
    assert rig.nav.armed
