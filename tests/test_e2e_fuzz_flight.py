"""Fuzzing in flight: while a pymavlink ground station flies the square mission in AUTO against real
``mars-sitl`` processes, a second socket sends a seeded stream of hostile datagrams (``fuzz_stream``: random,
bit-flipped, truncated, oversized, MAVLink 1 and 2, wrong-target and every-message-with-random-fields) to the
vehicle's GCS port.  Pass: neither process crashes, the mission, the parameter table and the mode sequence
are what the ground station made them, every waypoint is reached within tolerance (truth), and the vehicle's
own GCS-link counters (printed at exit) account for every fuzz datagram: used, bad, unknown, not for us."""

from __future__ import annotations

import json
import re
import socket
import threading
import time

import pytest
from e2e_helpers import Gcs, Sitl, Truth, assert_mission_flown, landed_and_disarmed, mav, square_mission
from fuzz_stream import datagrams

from gcs_tools import geo

pytestmark = pytest.mark.timeout(400)
AUTO, LAND = 3, 9


class Fuzzer:
    """Sends ``rate_hz`` fuzz datagrams a second (wall) to ``addr`` from its own socket until stopped."""

    def __init__(self, addr: tuple[str, int], seed: int, sysid: int, rate_hz: float = 300.0):
        self.addr, self.rate_hz = addr, rate_hz
        self.stream = datagrams(seed, sysid)
        self.sent: dict[str, int] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        nxt = time.monotonic()
        while not self._stop.is_set():
            kind, data = next(self.stream)
            try:
                self.sock.sendto(data, self.addr)
                self.sent[kind] = self.sent.get(kind, 0) + 1
            except OSError:
                pass
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    def __enter__(self) -> Fuzzer:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    @property
    def total(self) -> int:
        return sum(self.sent.values())


def params_of(g: Gcs, timeout: float = 20.0) -> dict:
    g.conn.mav.param_request_list_send(g.target, 1)
    got, count, end = {}, None, time.monotonic() + timeout
    while time.monotonic() < end and (count is None or len(got) < count):
        m = g.recv(("PARAM_VALUE",), 1.0)
        if m is not None:
            count = m.param_count
            got[m.param_id] = m.param_value
    assert count is not None and len(got) == count, f"parameter list incomplete: {len(got)} of {count}"
    return got


def fly_fuzzed(tmp_path, seed: int, rate_hz: float):
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        assert g.connect(60) == sitl.sysid
        home = g.home()
        rows = square_mission(home)
        assert g.upload(rows) == mav.MAV_MISSION_ACCEPTED
        params_before = params_of(g)
        targets = {s: geo.latlon_to_offset(home, r[6] * 1e-7, r[7] * 1e-7) for s, r in enumerate(rows)
                   if r[1] == mav.MAV_CMD_NAV_WAYPOINT}
        vehicle_addr = next(iter(g.conn.clients))           # where the vehicle sends from (its GCS port)
        assert g.arm().result == mav.MAV_RESULT_ACCEPTED, g.texts()
        with Fuzzer(vehicle_addr, seed, sitl.sysid, rate_hz) as fz:
            assert g.set_mode(AUTO).result == mav.MAV_RESULT_ACCEPTED, g.texts()
            airborne = [False]
            g.wait(lambda: landed_and_disarmed(g, airborne), 300, "landed and disarmed")
        g.pump(0.5)
        mission_after = g.download()
        params_after = params_of(g)
        modes = list(g.seen.modes)
    err = sitl.stderr()
    stats = json.loads(re.findall(r"autopilot: gcs link (\{.*\})", err)[-1])
    return fz, rows, targets, mission_after, params_before, params_after, modes, stats, Truth.load(sitl.tlog), g


def test_fuzzed_mission_flight(tmp_path):
    fz, rows, targets, mission, p0, p1, modes, stats, truth, g = fly_fuzzed(tmp_path, seed=7, rate_hz=300.0)
    assert fz.total > 1000 and set(fz.sent) >= {"random", "bitflip", "truncated", "oversized", "mavlink1",
                                                "wrong_sysid", "any_message"}, fz.sent
    assert [(it.command, it.x, it.y) for it in mission] == [(r[1], r[6], r[7]) for r in rows]
    assert p1 == p0                                        # not one parameter changed
    assert modes[-1] in (AUTO, LAND) and set(modes) <= {5, AUTO, LAND}, modes   # LOITER -> AUTO (-> LAND)
    assert_mission_flown(g.seen.reached, targets, truth, "fuzzed pymavlink")
    # the vehicle's counters account for every fuzz datagram (and the ground station's own traffic)
    assert stats["datagrams"] >= fz.total
    rejected = stats["bad_datagrams"] + stats["ignored"] + stats["unknown_msgid"] + stats["oversized"]
    assert rejected >= 0.95 * fz.total, (stats, fz.sent)
    print(f"fuzzed flight: {fz.total} datagrams {fz.sent}; vehicle counters {stats}")
