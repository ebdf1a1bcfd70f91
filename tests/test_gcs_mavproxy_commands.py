"""MAVProxy's usual commands against the GCS endpoint (ArduCopter personality) and the fake navigator, MAVProxy
fed on standard input: ``set streamrate`` (REQUEST_DATA_STREAM), ``param set / show / load``, ``wp load / list /
set``, ``fence load / list``, ``rally load / list``, ``mode GUIDED``, ``arm throttle``, ``guided LAT LON ALT``
(a MISSION_ITEM_INT with current = 2), and the mode names MAVProxy prints for the vehicle's heartbeat."""

from __future__ import annotations

import pytest
from mavproxy_driver import MavProxy, mavproxy_exe
from test_gcs_endpoint_clients import HOME, Serviced, free_port, wait_for
from test_gcs_endpoint_harness import FakeNav

from autopilot.vehicle_api import Mode

pytestmark = pytest.mark.timeout(240)


def _wpl(rows: list[tuple]) -> str:
    out = ["QGC WPL 110"]
    for i, (cur, frame, cmd, p1, lat, lon, alt) in enumerate(rows):
        out.append(f"{i}\t{cur}\t{frame}\t{cmd}\t{p1}\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.2f}\t1")
    return "\n".join(out) + "\n"


def test_mavproxy_usual_commands(tmp_path):
    if mavproxy_exe() is None:
        pytest.skip("mavproxy.py not installed")
    lat0, lon0 = HOME.lat_deg, HOME.lon_deg
    d = 1e-4
    (tmp_path / "m.txt").write_text(_wpl([(1, 0, 16, 0, lat0, lon0, HOME.alt_m), (0, 3, 22, 0, lat0, lon0, 5),
                                          (0, 3, 16, 0, lat0 + d, lon0, 5), (0, 3, 16, 0, lat0 + d, lon0 + d, 5),
                                          (0, 3, 21, 0, lat0, lon0, 0)]))
    (tmp_path / "fence.txt").write_text(_wpl([(0, 0, 5001, 4, lat0 - d, lon0 - d, 0),
                                              (0, 0, 5001, 4, lat0 + d, lon0 - d, 0),
                                              (0, 0, 5001, 4, lat0 + d, lon0 + d, 0),
                                              (0, 0, 5001, 4, lat0 - d, lon0 + d, 0)]))
    (tmp_path / "rally.txt").write_text(_wpl([(0, 3, 5100, 0, lat0 + d, lon0, 10)]))
    (tmp_path / "p.parm").write_text("SR_SLOW_HZ 0.5\nSR_HOME_HZ 0.25\n")
    port = free_port()
    nav = FakeNav(store_rally=True)
    with Serviced(nav, port) as srv, MavProxy(port, tmp_path) as mp:
        store = srv.ep.params
        say, printed = mp.say, mp.printed
        assert wait_for(lambda: printed("online system 1"), 60.0), "MAVProxy never saw the vehicle"
        # MAVProxy names the mode from our HEARTBEAT (ArduCopter numbering for an ArduPilot COAXIAL)
        assert wait_for(lambda: printed("LOITER>") or printed("Mode LOITER"), 10.0), mp.tail(5)
        say("set streamrate 2")
        assert wait_for(lambda: srv.ep.schedule.interval_us.get("ATTITUDE") == 500_000, 10.0), \
            srv.ep.schedule.interval_us.get("ATTITUDE")
        assert wait_for(lambda: printed(f"Received {len(store)} parameters"), 30.0), mp.tail(10)
        say("param set SR_NAV_HZ 2")
        assert wait_for(lambda: store.get("SR_NAV_HZ") == 2.0, 10.0), mp.tail(30)
        say("param show SR_NAV_HZ")
        assert wait_for(lambda: printed("SR_NAV_HZ        2.0") or printed("SR_NAV_HZ 2.0"), 10.0), mp.tail(5)
        say("param load p.parm")
        assert wait_for(lambda: store.get("SR_SLOW_HZ") == 0.5 and store.get("SR_HOME_HZ") == 0.25, 15.0)
        say("wp load m.txt")
        assert wait_for(lambda: len(nav.missions[0]) == 5, 20.0), "mission not uploaded"
        say("wp list")
        assert wait_for(lambda: printed("Requesting 5 waypoints") or printed("Saved 5 waypoints"), 10.0)
        say("wp set 2")
        assert wait_for(lambda: ("set_current", 2) in nav.calls, 10.0)
        say("fence load fence.txt")
        assert wait_for(lambda: len(nav.missions[1]) == 4, 20.0), "fence not uploaded"
        say("fence list")
        assert wait_for(lambda: printed("Requesting 4 fence"), 10.0) or printed("4 fence")
        say("rally load rally.txt")
        assert wait_for(lambda: len(nav.missions[2]) == 1, 20.0), "rally not uploaded"
        say("mode GUIDED")
        assert wait_for(lambda: nav.mode == Mode.GUIDED, 10.0)
        assert wait_for(lambda: printed("GUIDED>") or printed("Mode GUIDED"), 10.0)
        say("arm throttle")
        assert wait_for(lambda: nav.armed, 10.0)
        say(f"guided {lat0 + d:.7f} {lon0:.7f} 4")
        assert wait_for(lambda: any(c[0] == "reposition" for c in nav.calls), 10.0), nav.calls[-5:]
    _, ned, _ = [c for c in nav.calls if c[0] == "reposition"][-1]
    assert ned[0] == pytest.approx(HOME.to_ned(lat0 + d, lon0, HOME.alt_m)[0], abs=0.05)
    assert ned[2] == pytest.approx(-4.0, abs=0.01)          # MAVProxy's default guided frame: above home
    assert [i.command for i in nav.missions[0]] == [16, 22, 16, 16, 21]
    assert {i.command for i in nav.missions[1]} == {5001} and nav.missions[2][0].command == 5100


def test_mavproxy_interoperates_with_signing(tmp_path):
    """The vehicle keyed with sha256("mars-pass") (MAVProxy's passphrase rule): MAVProxy without the key is
    refused; after `signing key mars-pass` its commands are accepted and it reads the vehicle's signed
    frames."""
    import hashlib

    from autopilot.gcs.signing import Signing

    if mavproxy_exe() is None:
        pytest.skip("mavproxy.py not installed")
    port = free_port()
    nav = FakeNav()
    with Serviced(nav, port) as srv:
        srv.ep.signing = Signing(hashlib.sha256(b"mars-pass").digest())
        srv.ep.signing.prepare_outgoing(srv.ep.mav)
        with MavProxy(port, tmp_path) as mp:
            assert wait_for(lambda: mp.printed("online system 1"), 60.0), mp.tail(10)
            mp.say("mode GUIDED")
            assert not wait_for(lambda: nav.mode == Mode.GUIDED, 3.0)            # unsigned: refused
            assert srv.ep.refused["unsigned"] > 0
            mp.say("signing key mars-pass")
            mp.say("mode GUIDED")
            assert wait_for(lambda: nav.mode == Mode.GUIDED, 10.0), mp.tail(10)
            mp.say("arm throttle")
            assert wait_for(lambda: nav.armed, 10.0)
            assert srv.ep.signing.accepted > 0 and srv.ep.refused["forged"] == 0
