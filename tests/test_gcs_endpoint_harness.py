"""Test rig for the GCS endpoint: a fake navigator implementing ``VehicleCommands`` and a pymavlink client
on a real UDP socket (127.0.0.1, an ephemeral port per rig).  Simulation time advances 2 ms (one control
step) per ``service`` call; the wall clock is a fake the tests move by hand.

Imported by the other ``tests/test_gcs_endpoint*.py`` files; its own tests check the fake and the rig.
"""

from __future__ import annotations

import math
import os

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from autopilot.gcs import GcsEndpoint  # noqa: E402
from autopilot.gcs.settings import GcsParams  # noqa: E402
from autopilot.params import ParamStore  # noqa: E402
from autopilot.vehicle_api import (  # noqa: E402
    Event,
    LandedState,
    MissionItem,
    MissionResult,
    Mode,
    Result,
    VehicleStatus,
)

M = mavutil.mavlink
STEP_US = 2000
NAV_CMDS = {16, 19, 20, 21, 22, 177, 178}
GLOBAL_FRAMES = {0, 3, 5, 6}


class FakeNav:
    """A navigator that records every call and keeps just enough state to answer like the real one."""

    def __init__(self, prearm_ok: bool = True, store_rally: bool = False):
        self.calls: list[tuple] = []
        self.armed = False
        self.mode = Mode.LOITER
        self.prearm_ok = prearm_ok
        self.store_rally = store_rally
        self.missions: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self.current = 0
        self.position = (1.0, 2.0, -3.0)
        self.events: list[Event] = []
        self.link_calls: list[bool] = []
        self.status_calls = 0

    # ---- commands
    def arm(self, force: bool = False) -> Result:
        self.calls.append(("arm", force))
        if not (self.prearm_ok or force):
            return Result(4, "PreArm: estimator not aligned")
        self.armed = True
        return Result(0)

    def disarm(self, force: bool = False) -> Result:
        self.calls.append(("disarm", force))
        self.armed = False
        return Result(0)

    def set_mode(self, mode: Mode) -> Result:
        self.calls.append(("set_mode", mode))
        if mode == Mode.STABILIZE:
            return Result(2, "STABILIZE needs a pilot")
        self.mode = mode
        return Result(0)

    def takeoff(self, altitude_m: float) -> Result:
        self.calls.append(("takeoff", altitude_m))
        return Result(0) if self.armed else Result(2, "takeoff: not armed")

    def land(self) -> Result:
        self.calls.append(("land",))
        self.mode = Mode.LAND
        return Result(0)

    def return_to_launch(self) -> Result:
        self.calls.append(("rtl",))
        self.mode = Mode.RTL
        return Result(0)

    def start_mission(self, first: int = 0, last: int = -1) -> Result:
        self.calls.append(("start_mission", first, last))
        if not self.missions[0]:
            return Result(2, "no mission")
        self.mode = Mode.AUTO
        return Result(0)

    def set_current(self, seq: int) -> Result:
        self.calls.append(("set_current", seq))
        if not 0 <= seq < len(self.missions[0]):
            return Result(2, f"no item {seq}")
        self.current = seq
        self.events.append(Event("mission_current", seq))
        return Result(0)

    def change_speed(self, speed_mps: float) -> Result:
        self.calls.append(("change_speed", speed_mps))
        return Result(0) if speed_mps <= 10.0 else Result(2, "speed too high")

    def reposition(self, ned: tuple, yaw: float | None) -> Result:
        self.calls.append(("reposition", ned, yaw))
        return Result(0) if self.mode == Mode.GUIDED else Result(2, "reposition: not in GUIDED")

    def set_position_target(self, ned, velocity, yaw) -> Result:
        self.calls.append(("target", ned, velocity, yaw))
        return Result(0)

    def validate_item(self, item: MissionItem) -> MissionResult:
        if item.mission_type == 1:
            return MissionResult(0) if 5001 <= item.command <= 5004 else MissionResult(3, "not a fence item")
        if item.mission_type == 2:
            return MissionResult(0) if self.store_rally else MissionResult(3, "rally points not stored")
        if item.command not in NAV_CMDS:
            return MissionResult(3, f"command {item.command} not supported")
        if item.frame not in GLOBAL_FRAMES | {2}:
            return MissionResult(2, f"frame {item.frame} not supported")
        if item.frame in GLOBAL_FRAMES and not -900_000_000 <= item.x <= 900_000_000:
            return MissionResult(10, "latitude out of range")
        if item.z > 100.0:
            return MissionResult(12, "altitude above the fence")
        return MissionResult(0)

    def set_mission(self, items: list[MissionItem], mission_type: int = 0) -> MissionResult:
        self.calls.append(("set_mission", mission_type, len(items)))
        if mission_type == 2 and not self.store_rally:
            return MissionResult(3, "rally points not stored")
        self.missions[mission_type] = list(items)
        return MissionResult(0)

    def mission(self, mission_type: int = 0) -> list[MissionItem]:
        return list(self.missions[mission_type])

    def gcs_link(self, lost: bool) -> None:
        self.link_calls.append(lost)

    def status(self) -> VehicleStatus:
        self.status_calls += 1
        return VehicleStatus(
            armed=self.armed, mode=self.mode,
            landed_state=LandedState.IN_AIR if self.armed else LandedState.ON_GROUND,
            position_ned=self.position, velocity_ned=(0.5, -0.25, -0.1),
            attitude_q=(math.cos(0.25), 0.0, 0.0, math.sin(0.25)),     # yaw 0.5 rad
            rates_frd=(0.01, 0.02, 0.03), mission_seq=self.current, mission_count=len(self.missions[0]),
            mission_state=3 if self.mode == Mode.AUTO else 2, battery_remaining_pct=87.0,
            battery_voltage_v=24.6, battery_current_a=14.2, battery_consumed_wh=3.5,
            ekf_flags=0x1FF, ekf_variances=(0.1, 0.2, 0.3, 0.0, 0.0),
            sensors_present=0x20, sensors_enabled=0x20, sensors_health=0x20, prearm_ok=self.prearm_ok,
            wp_distance_m=12.4, target_bearing_rad=math.radians(90.0))

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out


class FakeClock:
    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


def gcs_store() -> ParamStore:
    s = ParamStore()
    s.add_component("gcs", GcsParams())
    return s


class Rig:
    """Endpoint + fake navigator + pymavlink client (``udpin`` on an ephemeral port = the endpoint's --out)."""

    def __init__(self, nav: FakeNav | None = None, store: ParamStore | None = None, **kw):
        self.nav = nav or FakeNav()
        self.store = store or gcs_store()
        self.clock = kw.pop("wall_clock", None) or FakeClock()
        self.client = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
        port = self.client.port.getsockname()[1]
        self.ep = GcsEndpoint(self.nav, self.store, out=f"udp:127.0.0.1:{port}", wall_clock=self.clock, **kw)
        self.t = 0
        self.received: list = []
        self.wait("HEARTBEAT")           # the client now knows where the vehicle is

    def close(self) -> None:
        self.ep.close()
        self.client.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def mav(self):
        return self.client.mav

    def step(self, n: int = 1) -> list:
        """Advance n control steps; return the messages the client received meanwhile."""
        got = []
        for _ in range(n):
            self.t += STEP_US
            self.ep.service(self.t)
            while True:
                m = self.client.recv_match(blocking=False)
                if m is None:
                    break
                if m.get_type() != "BAD_DATA":
                    got.append(m)
        self.received.extend(got)
        return got

    def collect(self, steps: int, types: str | tuple | None = None) -> list:
        got = self.step(steps)
        if types is None:
            return got
        types = (types,) if isinstance(types, str) else types
        return [m for m in got if m.get_type() in types]

    def wait(self, mtype: str, cond=lambda m: True, steps: int = 3000):
        for _ in range(steps):
            for m in self.step():
                if m.get_type() == mtype and cond(m):
                    return m
        raise AssertionError(f"no {mtype} within {steps} steps")

    def command(self, cmd: int, *p: float, confirmation: int = 0, target: int = 1, comp: int = 1) -> list:
        """Send COMMAND_LONG and return every COMMAND_ACK for it seen in the next 50 steps."""
        params = list(p) + [0.0] * (7 - len(p))
        self.mav.command_long_send(target, comp, cmd, confirmation, *params)
        return [m for m in self.collect(50, "COMMAND_ACK") if m.command == cmd]

    def raw(self, data: bytes) -> None:
        self.client.port.sendto(data, self.ep.local_address)


# ---- the rig's own checks ------------------------------------------------------------------------------

def test_rig_connects_and_fake_nav_records_calls():
    with Rig() as rig:
        acks = rig.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert [a.result for a in acks] == [0]
        assert rig.nav.calls == [("arm", False)] and rig.nav.armed


def test_fake_nav_validates_like_the_real_one():
    nav = FakeNav()
    assert nav.validate_item(MissionItem(0, 3, 16, x=184447000, y=774508000, z=5.0)).code == 0
    assert nav.validate_item(MissionItem(0, 3, 999)).code == 3
    assert nav.validate_item(MissionItem(0, 1, 16)).code == 2
    assert nav.validate_item(MissionItem(0, 3, 16, x=950_000_000)).code == 10
