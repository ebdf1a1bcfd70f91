"""MAVSDK-Python's published examples (github mavlink/MAVSDK-Python, ``examples/``), replayed against real
``mars-sitl`` processes with the gRPC MAVSDK-Python (package ``mavsdk-grpc``, import ``mavsdk_grpc``: the API
those examples use, ``System()`` / ``connect()``, with its bundled ``mavsdk_server``).

Each test makes the same calls in the same order as one example (``takeoff_and_land.py``, ``telemetry.py``,
``geofence.py``, ``mission_raw.py``, ``goto.py``, ``mission.py``, ``offboard_position_ned.py``,
``offboard_velocity_ned.py``), at the examples' home (PX4's default, 47.397742 N 8.545594 E, 488 m) and then
checks what the vehicle did: through MAVSDK's own telemetry (flight mode, armed, in air) and the flight record's
ground truth.  Differences from the examples, all test plumbing: the vehicle's UDP port and the gRPC port are
free ones taken per test (the examples hard-code 14540 and 50051, so two runs could not share a machine); the
simulation runs at ``SPEEDUP`` x real time and every ``asyncio.sleep`` of an example is divided by it, so each
phase lasts the same SIMULATED time as in the example; the examples' endless tails (``while True: sleep``)
are replaced by waiting for the outcome.  The published examples themselves run unmodified against
``mars-sitl --speedup 1 --out udp:127.0.0.1:14540 --home 47.397742,8.545594,488`` (README).

MAVSDK sees the vehicle as ArduPilot (HEARTBEAT autopilot ARDUPILOTMEGA, type COAXIAL): Offboard and goto
switch to GUIDED (MAVSDK's FlightMode.OFFBOARD), Hold to LOITER (HOLD), Mission to AUTO (MISSION).
"""

from __future__ import annotations

import asyncio
import math
import socket

import pytest
from e2e_helpers import Sitl, Truth, horiz

mavsdk_grpc = pytest.importorskip("mavsdk_grpc")
from mavsdk_grpc import System  # noqa: E402
from mavsdk_grpc.geofence import (  # noqa: E402
    Circle,
    FenceType,
    GeofenceData,
    GeofenceError,
    GeofenceResult,  # noqa: E402
    Point,
    Polygon,
)
from mavsdk_grpc.mission import MissionItem, MissionPlan  # noqa: E402
from mavsdk_grpc.offboard import PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk_grpc.telemetry import FixType, FlightMode  # noqa: E402

from autopilot.geodesy import Home  # noqa: E402

pytestmark = pytest.mark.timeout(400)
PX4_HOME = (47.397742, 8.545594, 488.0)
HOME = Home(*PX4_HOME)
SPEEDUP = 2.0


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def sitl(tmp_path, speedup: float = SPEEDUP) -> Sitl:
    return Sitl(tmp_path, speedup=speedup, feedback="ekf",
                extra=["--home", ",".join(f"{v:.7f}" for v in PX4_HOME)])


def run(coro, timeout_s: float):
    return asyncio.run(asyncio.wait_for(coro, timeout_s))


async def sleep(example_seconds: float, speedup: float = SPEEDUP) -> None:
    """An example's ``asyncio.sleep``, as the same SIMULATED time at ``speedup``."""
    await asyncio.sleep(example_seconds / speedup)


async def first(stream):
    async for x in stream:
        return x


class Drone:
    """``System()`` on a free gRPC port connected to the vehicle's port; the mavsdk_server is killed on exit."""

    def __init__(self, port: int):
        self.system = System(port=free_tcp_port())
        self.port = port
        self.texts: list[str] = []
        self._texts_task = None

    async def __aenter__(self) -> System:
        d = self.system
        await d.connect(system_address=f"udpin://127.0.0.1:{self.port}")
        self._texts_task = asyncio.ensure_future(self._status_texts())
        async for state in d.core.connection_state():      # the examples' "Waiting for drone to connect..."
            if state.is_connected:
                break
        return d

    async def _status_texts(self) -> None:
        try:
            async for st in self.system.telemetry.status_text():
                self.texts.append(st.text)
        except asyncio.CancelledError:
            return

    async def __aexit__(self, *exc) -> None:
        if self._texts_task is not None:
            self._texts_task.cancel()
        self.system._stop_mavsdk_server()


async def global_position_ok(d: System) -> None:
    """The examples' "Waiting for drone to have a global position estimate..."."""
    async for health in d.telemetry.health():
        if health.is_global_position_ok and health.is_home_position_ok:
            return


async def wait_until(stream, pred, what: str, timeout_s: float):
    async def _wait():
        async for x in stream:
            if pred(x):
                return x
    try:
        return await asyncio.wait_for(_wait(), timeout_s)
    except asyncio.TimeoutError:
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}") from None


async def landed_and_disarmed(d: System, timeout_s: float) -> None:
    await wait_until(d.telemetry.in_air(), lambda a: not a, "on the ground", timeout_s)
    await wait_until(d.telemetry.armed(), lambda a: not a, "disarmed", timeout_s)


def ned_of(lat: float, lon: float) -> tuple[float, float]:
    n, e, _ = HOME.to_ned(lat, lon, HOME.alt_m)
    return n, e


# ---------------------------------------------------------------------------------------------- CI set
def test_takeoff_and_land(tmp_path):
    """takeoff_and_land.py: health, arm, takeoff (MAVSDK's default 2 m), 10 s, land; then: down and disarmed."""
    modes = []

    async def example(port):
        async with Drone(port) as d:
            await global_position_ok(d)
            modes.append(await first(d.telemetry.flight_mode()))
            await d.action.arm()
            await d.action.takeoff()
            await sleep(10)
            modes.append(await first(d.telemetry.flight_mode()))
            assert await first(d.telemetry.in_air())
            await d.action.land()
            modes.append(await wait_until(d.telemetry.flight_mode(), lambda m: m == FlightMode.LAND, "LAND", 10))
            await landed_and_disarmed(d, 60)

    with sitl(tmp_path) as s:
        run(example(s.port), 200)
    truth = Truth.load(s.tlog)
    assert modes == [FlightMode.HOLD, FlightMode.OFFBOARD, FlightMode.LAND]     # LOITER, GUIDED, LAND
    assert 1.8 <= truth.max_height() <= 2.3
    assert horiz(truth.final(), (0.0, 0.0)) < 0.3
    assert truth.final()[2] > -0.25                      # resting on its feet (CoM ~0.19 m up)


def test_telemetry_geofence_mission_raw_and_offboard_mode(tmp_path):
    """telemetry.py (battery, GPS info, in air, position), geofence.py (an inclusion square and MAVSDK's
    "no circle"), mission_raw.py (two raw waypoints 30 m up, ~295 m north), then Offboard.start()/stop() on
    the ground: offboard enters GUIDED (MAVSDK: OFFBOARD), never RTL or AUTO, and stop() holds (LOITER)."""
    got = {}

    async def example(port):
        async with Drone(port) as d:
            got["battery"] = await first(d.telemetry.battery())
            got["gps"] = await first(d.telemetry.gps_info())
            got["in_air"] = await first(d.telemetry.in_air())
            got["position"] = await first(d.telemetry.position())
            # geofence.py
            home = await first(d.telemetry.home())
            lat, lon = home.latitude_deg, home.longitude_deg
            await sleep(1)
            poly = Polygon([Point(lat - 0.0001, lon - 0.0001), Point(lat + 0.0001, lon - 0.0001),
                            Point(lat + 0.0001, lon + 0.0001), Point(lat - 0.0001, lon + 0.0001)],
                           FenceType.INCLUSION)
            try:
                await d.geofence.upload_geofence(GeofenceData([poly], [Circle(Point(0, 0), 0, FenceType.INCLUSION)]))
                got["fence_client_refused"] = False
            except GeofenceError as exc:
                # mavsdk_server 4.0.5 (mavsdk-grpc) refuses a radius-0 circle itself, before any message is sent
                # (the published example uploads fine with mavsdk 3.17.4's server, measured); the vehicle's
                # own acceptance of the "no circle" item is tested at the protocol level
                assert exc._result.result == GeofenceResult.Result.INVALID_ARGUMENT
                got["fence_client_refused"] = True
                await d.geofence.upload_geofence(GeofenceData([poly], []))
            # mission_raw.py
            from mavsdk_grpc import mission_raw
            items = [mission_raw.MissionItem(0, 3, 16, 1, 1, 0, 10, 0, float("nan"), int(47.40271757 * 10**7),
                                             int(8.54285027 * 10**7), 30.0, 0),
                     mission_raw.MissionItem(1, 3, 16, 0, 1, 0, 10, 0, float("nan"), int(47.40271757 * 10**7),
                                             int(8.54361892 * 10**7), 30.0, 0)]
            await d.mission_raw.upload_mission(items)
            got["mission"] = await d.mission_raw.download_mission()
            # offboard_*.py up to start(), then stop(), without flying
            await global_position_ok(d)
            await d.action.arm()
            await d.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
            await d.offboard.start()
            got["offboard_mode"] = await wait_until(d.telemetry.flight_mode(),
                                                    lambda m: m != FlightMode.HOLD, "a new mode", 5)
            got["offboard_active"] = await d.offboard.is_active()
            await d.offboard.stop()
            got["after_stop"] = await wait_until(d.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD,
                                                 "HOLD", 5)
            await d.action.disarm()

    with sitl(tmp_path) as s:
        run(example(s.port), 200)
    assert got["battery"].remaining_percent == pytest.approx(100.0, abs=1.0)
    assert got["gps"].num_satellites == 0 and got["gps"].fix_type == FixType.NO_GPS
    assert got["in_air"] is False
    p = got["position"]
    assert (p.latitude_deg, p.longitude_deg) == pytest.approx(PX4_HOME[:2], abs=1e-6)
    assert p.absolute_altitude_m == pytest.approx(PX4_HOME[2], abs=0.5)
    m = got["mission"]
    assert [(i.seq, i.command, i.frame) for i in m] == [(0, 16, 3), (1, 16, 3)]
    assert m[1].y == int(8.54361892 * 10**7) and m[1].z == pytest.approx(30.0)
    assert got["offboard_mode"] == FlightMode.OFFBOARD and got["offboard_active"]
    assert got["after_stop"] == FlightMode.HOLD


# ---------------------------------------------------------------------------------------------- slow set
@pytest.mark.slow
def test_goto(tmp_path):
    """goto.py: takeoff, 1 s, goto_location(47.397606, 8.543060, home + 20 m): ~102 m west, 20 m up (on Mars's
    radius).  The example then idles; here: until the vehicle is there, then it lands (RTL) on its own."""
    target = ned_of(47.397606, 8.543060)

    async def example(port):
        async with Drone(port) as d:
            await global_position_ok(d)
            home = await first(d.telemetry.home())
            alt = home.absolute_altitude_m
            await d.action.arm()
            await d.action.takeoff()
            await sleep(1)
            await d.action.goto_location(47.397606, 8.543060, alt + 20.0, 0)

            def there(pv):
                p = pv.position
                return math.hypot(p.north_m - target[0], p.east_m - target[1]) < 1.0 and p.down_m < -19.0
            await wait_until(d.telemetry.position_velocity_ned(), there, "the goto target", 150)
            await d.action.return_to_launch()
            await landed_and_disarmed(d, 200)

    with sitl(tmp_path, speedup=0.0) as s:
        run(example(s.port), 380)
    truth = Truth.load(s.tlog)
    assert 19.5 <= truth.max_height() <= 21.0
    assert horiz(truth.final(), (0.0, 0.0)) < 1.0


@pytest.mark.slow
def test_mission(tmp_path):
    """mission.py: three waypoints 25 m up at 10 m/s (clamped to the vehicle's limit, announced), return to
    launch after the mission, arm, start, until it has landed."""
    wps = [(47.398039859999997, 8.5455725400000002), (47.398036222362471, 8.5450146439425509),
           (47.397825620791885, 8.5450092830163271)]
    progress = []

    async def example(port):
        async with Drone(port) as drone:
            items = [MissionItem(lat, lon, 25, 10, True, float("nan"), float("nan"),
                                 MissionItem.CameraAction.NONE, float("nan"), float("nan"), float("nan"),
                                 float("nan"), float("nan"), MissionItem.VehicleAction.NONE) for lat, lon in wps]
            await drone.mission.set_return_to_launch_after_mission(True)
            await drone.mission.upload_mission(MissionPlan(items))
            await global_position_ok(drone)
            await drone.action.arm()
            await drone.mission.start_mission()

            async def track():
                async for mp in drone.mission.mission_progress():
                    progress.append((mp.current, mp.total))
            task = asyncio.ensure_future(track())
            await wait_until(drone.telemetry.in_air(), bool, "in the air", 60)
            await landed_and_disarmed(drone, 300)
            task.cancel()
            return drone

    with sitl(tmp_path, speedup=0.0) as s:
        run(example(s.port), 380)
    truth = Truth.load(s.tlog)
    for lat, lon in wps:
        n, e = ned_of(lat, lon)
        passed = min(math.hypot(p[0] - n, p[1] - e) for p in truth.ned)
        assert passed < 1.0, (lat, lon, passed)
    assert 24.0 <= truth.max_height() <= 26.0
    assert horiz(truth.final(), (0.0, 0.0)) < 1.0
    assert progress and progress[-1][0] >= 3


@pytest.mark.slow
def test_offboard_position_ned(tmp_path):
    """offboard_position_ned.py: (0,0,-5), (5,0,-5) facing east, (5,10,-5), (0,10,0) facing south -- the last one
    is the ground: the vehicle flies there and lands -- then offboard stop (MAVSDK: HOLD = LOITER), which holds
    the landing where it is, as asked.  Then (test plumbing) land, to see where it comes down."""
    seen = {}

    async def example(port):
        async with Drone(port) as d:
            await global_position_ok(d)
            await d.action.arm()
            await d.offboard.set_position_ned(PositionNedYaw(0.0, 0.0, 0.0, 0.0))
            await d.offboard.start()
            for name, sp, secs in (("up", (0.0, 0.0, -5.0, 0.0), 10), ("north", (5.0, 0.0, -5.0, 90.0), 10),
                                   ("east", (5.0, 10.0, -5.0, 90.0), 15), ("down", (0.0, 10.0, 0.0, 180.0), 10)):
                await d.offboard.set_position_ned(PositionNedYaw(*sp))
                await sleep(secs)
                pv = await first(d.telemetry.position_velocity_ned())
                seen[name] = (pv.position, pv.velocity)
            try:
                await d.offboard.stop()
            except Exception as exc:          # the example prints the error and ends
                seen["stop_error"] = str(exc)
            seen["after_stop"] = await wait_until(d.telemetry.flight_mode(), lambda m: m == FlightMode.HOLD,
                                                  "HOLD", 5)
            await d.action.land()
            await landed_and_disarmed(d, 60)

    with sitl(tmp_path) as s:
        run(example(s.port), 380)
    for name, want in (("up", (0, 0, -5)), ("north", (5, 0, -5)), ("east", (5, 10, -5))):
        p, _ = seen[name]
        assert math.dist((p.north_m, p.east_m, p.down_m), want) < 0.5, (name, p)
    p, v = seen["down"]                      # 10 s after the ground target: over it, on the way down
    assert math.hypot(p.north_m - 0.0, p.east_m - 10.0) < 0.5 and p.down_m > -4.9 and v.down_m_s > 0.1, (p, v)
    truth = Truth.load(s.tlog)
    assert horiz(truth.final(), (0.0, 10.0)) < 0.5 and truth.final()[2] > -0.25


@pytest.mark.slow
def test_offboard_velocity_ned(tmp_path):
    """offboard_velocity_ned.py: up 2 m/s, N, S, W, E at 2 m/s (4 s each), turn, down 1 m/s, stop."""
    seen = {}

    async def example(port):
        async with Drone(port) as d:
            await global_position_ok(d)
            await d.action.arm()
            await d.offboard.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
            await d.offboard.start()
            for name, v, secs in (("up", (0, 0, -2.0, 0), 4), ("north", (2.0, 0, 0, 90), 4),
                                  ("south", (-2.0, 0, 0, 270), 4), ("west", (0, -2.0, 0, 90), 4),
                                  ("east", (0, 2.0, 0, 90), 4), ("turn", (0, 0, 0, 180), 2),
                                  ("down", (0, 0, 1.0, 0), 4)):
                await d.offboard.set_velocity_ned(VelocityNedYaw(*map(float, v)))
                await sleep(secs)
                pv = await first(d.telemetry.position_velocity_ned())
                seen[name], seen[name + "_v"] = pv.position, pv.velocity
            try:
                await d.offboard.stop()
            except Exception as exc:
                seen["stop_error"] = str(exc)

    with sitl(tmp_path) as s:
        run(example(s.port), 300)
    assert seen["up_v"].down_m_s < -1.5                 # ... and still climbing at ~2 m/s
    assert seen["up"].down_m < -1.0                     # 4 s from the ground: 2 s spin-up, then climbing at 2 m/s
    assert seen["north"].north_m - seen["up"].north_m > 5.0
    assert seen["west"].east_m - seen["south"].east_m < -5.0
    # a full reversal (W 2 m/s -> E 2 m/s): at GUID_ACCEL 1.5 m/s^2 the turn-around eats ~2.7 s of the 4 s leg
    assert seen["east"].east_m - seen["west"].east_m > 1.0 and seen["east_v"].east_m_s > 1.5
    assert seen["down"].down_m - seen["turn"].down_m > 2.5        # descending at ~1 m/s
