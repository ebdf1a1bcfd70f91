"""Bad input end to end (issue 8, "Bad input"): against ``mars-sitl --speedup 0`` flying a mission in AUTO,

- a garbage datagram, a truncated packet and an unknown message id, each followed by one COMMAND_LONG in the
  next datagram: every command is answered by its COMMAND_ACK (each datagram is parsed on its own);
- a command addressed to another system id: no ACK, nothing done;
- a PARAM_SET out of range: echoed with the value still in force, the reason as STATUSTEXT;
- an upload whose item is invalid (unsupported command; latitude out of range): the matching
  MAV_MISSION_RESULT, and the old mission kept (downloaded unchanged, and flown to its end);
- ``mars-gcs upload`` of a file that is not a mission and a wrong ``--connect`` string: one-line error,
  exit 2, no traceback, no traffic;

and, from the first waypoint on, no GCS heartbeats at all (the link is judged lost, AUTO carries on: the
same fact as ``test_e2e_linkloss``'s slow AUTO test, folded in here to save a flight); the flight is judged
by the same rule as the client tests: every waypoint within 0.5 m, touchdown within
0.5 m of the last one, disarmed.

Parameters end to end: a value set over MAVLink is written to the parameter file under ``--log`` (also by
MAV_CMD_PREFLIGHT_STORAGE), a restarted SITL reads it back, and a corrupt parameter file stops the start with
a one-line error and exit status 2.
"""

from __future__ import annotations

import struct
import subprocess
import sys

import pytest
from e2e_helpers import (
    BIN,
    ENV,
    REPO,
    Gcs,
    Sitl,
    Truth,
    assert_mission_flown,
    landed_and_disarmed,
    mav,
    square_mission,
)
from proc_helpers import gcs_port, lease_instance, run_in_group

from gcs_tools import geo
from sitl.launch import release_instance

pytestmark = pytest.mark.timeout(300)
AUTO = 3
POINTS = [(4.0, 0.0, 3.0), (4.0, 4.0, 3.0), (0.0, 4.0, 3.0), (0.0, 0.0, 3.0)]


def raw(g: Gcs, data: bytes) -> None:
    """One datagram to the vehicle (where its telemetry comes from: pymavlink's udpin server knows it)."""
    (addr,) = g.conn.clients
    g.conn.port.sendto(data, addr)


def acked(g: Gcs, cmd: int, *params: float, timeout: float = 3.0, target_system: int | None = None):
    """One COMMAND_LONG (no retry): its final COMMAND_ACK, or None."""
    return g.command(cmd, *params, timeout=timeout, tries=1, target_system=target_system)


def mars_gcs(g: Gcs, runs: list[list[str]], timeout: float = 90.0) -> list[subprocess.CompletedProcess]:
    """``mars-gcs ARGS`` for each of ``runs`` (side by side) while ``g`` keeps receiving and heartbeating: a
    ground station that stopped reading for the tools' start-up would lose the vehicle's messages in its
    full socket buffer."""
    exe = BIN / "mars-gcs"
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "gcs_tools.cli"]
    procs = [subprocess.Popen([*base, *a], cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for a in runs]
    try:
        g.wait(lambda: all(p.poll() is not None for p in procs), timeout, "the mars-gcs runs to exit")
        return [subprocess.CompletedProcess(p.args, p.returncode, *p.communicate(timeout=10)) for p in procs]
    finally:
        for p in procs:                      # by pid: only what this test started
            if p.poll() is None:
                p.kill()
                p.wait(timeout=10)


def one_line_error(p: subprocess.CompletedProcess) -> str:
    err = p.stderr.strip()
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


@pytest.mark.slow        # a whole mission; CI: each bad input at endpoint/CLI level (test_gcs_endpoint_*)
def test_bad_input_while_flying_keeps_the_mission(tmp_path):
    garbage = b"\xfd\x09\x00\x00\x07garbage that claims to be a frame"
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        g.connect(60)
        assert g.param_set("GCS_TIMEOUT", 2.5) == pytest.approx(2.5)
        home = g.home()
        # garbage, then one command in the next datagram
        for junk in (garbage, bytes(range(256)), b"\xfe\xf0" + b"\x00" * 10):
            raw(g, junk)
            ack = acked(g, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, junk[:8]
        # an unknown message id (a valid MAVLink 2 frame of id 0xABCDE with a made-up payload)
        raw(g, _unknown_message())
        assert acked(g, mav.MAV_CMD_GET_HOME_POSITION).result == mav.MAV_RESULT_ACCEPTED
        # a command for another vehicle: no ACK, nothing done
        assert acked(g, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=sitl.sysid + 1, timeout=1.0) is None
        assert not g.armed

        rows = square_mission(home, points=POINTS)
        targets = {seq: geo.latlon_to_offset(home, r[6] * 1e-7, r[7] * 1e-7) for seq, r in enumerate(rows)
                   if r[1] == mav.MAV_CMD_NAV_WAYPOINT}
        assert g.upload(rows) == mav.MAV_MISSION_ACCEPTED
        before = [(it.command, it.x, it.y, it.z) for it in g.download()]
        assert g.arm().result == mav.MAV_RESULT_ACCEPTED
        assert g.set_mode(AUTO).result == mav.MAV_RESULT_ACCEPTED
        first = min(targets)
        g.wait(lambda: any(s == first for s, _, _ in g.seen.reached), 120, f"waypoint {first}")
        g.heartbeats = False           # and the ground station falls silent: AUTO carries on (GCS_TIMEOUT 2.5 s)

        # while flying: refused parameter, refused missions, garbage, bad CLI input
        speed = g.param_set("WPNAV_SPEED", 1.0e6)
        assert speed == pytest.approx(2.0) and any("WPNAV_SPEED" in t for t in g.texts()), g.texts()
        bad_cmd = list(rows)
        bad_cmd[2] = (bad_cmd[2][0], 31000, *bad_cmd[2][2:])
        assert g.upload(bad_cmd) == mav.MAV_MISSION_UNSUPPORTED
        bad_lat = list(rows)
        f, c, p1, p2, p3, p4, _x, y, z = bad_lat[3]
        bad_lat[3] = (f, c, p1, p2, p3, p4, 91 * 10**7, y, z)
        assert g.upload(bad_lat) == mav.MAV_MISSION_INVALID_PARAM5_X
        raw(g, garbage)
        assert [(it.command, it.x, it.y, it.z) for it in g.download()] == before
        not_a_mission = tmp_path / "notes.txt"
        not_a_mission.write_text("these are my notes\nnot a mission\n")
        binary = tmp_path / "photo.plan"
        binary.write_bytes(struct.pack("<8d", *range(8)) + b"\xff\xfe\x00")
        bad_connect = ("udpin:127.0.0.1", "udp://127.0.0.1:14550")
        runs = [["upload", str(path), "--connect", f"udpin:127.0.0.1:{sitl.port + 2}"]
                for path in (not_a_mission, binary)]
        runs += [["upload", "missions/default.plan", "--connect", bad] for bad in bad_connect]
        results = mars_gcs(g, runs)
        for path, p in zip((not_a_mission, binary), results[:2], strict=True):
            assert path.name in one_line_error(p)
        for p in results[2:]:
            assert "--connect" in one_line_error(p)
        assert [(it.command, it.x, it.y, it.z) for it in g.download()] == before

        airborne = [True]
        g.wait(lambda: landed_and_disarmed(g, airborne), 180, "the old mission flown to its end")
        g.pump(0.5)
        final = g.ned
    assert_mission_flown(g.seen.reached, targets, Truth.load(sitl.tlog), "bad input", final)
    assert not g.armed
    texts = g.texts()
    assert any("Failsafe: GCS link lost: continuing mission" in t for t in texts), texts
    assert 6 not in g.seen.modes and g.seen.modes[-1] == AUTO, g.seen.modes      # never RTL


def _unknown_message() -> bytes:
    """A MAVLink 2 frame with a message id no dialect has (correct header, arbitrary CRC: the vehicle has no
    CRC extra for it and must drop it, and only it)."""
    msgid, payload = 0xABCDE, b"\x01\x02\x03\x04"
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 0, 255, 190, msgid & 0xFFFF, msgid >> 16)
    return hdr + payload + b"\x12\x34"


def _sitl_cmd(log_dir, inst: int) -> list[str]:
    return [sys.executable, "-m", "sitl.launch", "--speedup", "0", "--instance", str(inst), "--out",
            f"udp:127.0.0.1:{gcs_port(inst)}", "--log", str(log_dir), "--duration", "5"]


@pytest.mark.slow        # three SITL starts; CI: tests/test_gcs_autopilot_wiring.py in process
def test_parameters_survive_a_restart_and_a_corrupt_file_is_refused(tmp_path):
    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:
        g.connect(60)
        assert g.param_set("WPNAV_SPEED", 1.5) == pytest.approx(1.5)
        assert g.param_set("FENCE_ALT_MAX", 5000.0) == pytest.approx(30.0)        # out of range: refused
        assert g.param_set("GCS_TIMEOUT", 7.0) == pytest.approx(7.0)
        ack = g.command(mav.MAV_CMD_PREFLIGHT_STORAGE, 1)
        assert ack is not None and ack.result == mav.MAV_RESULT_ACCEPTED, g.texts()
        ack = g.command(mav.MAV_CMD_PREFLIGHT_STORAGE, 2)
        assert ack is not None and ack.result == mav.MAV_RESULT_UNSUPPORTED
        log_dir = sitl.log_dir
    saved = (log_dir / "params.parm").read_text()
    assert "WPNAV_SPEED,1.5\n" in saved and "GCS_TIMEOUT,7\n" in saved and "FENCE_ALT_MAX,30\n" in saved

    with Sitl(tmp_path) as sitl, Gcs(sitl.port) as g:       # the same --log directory: the same file
        g.connect(60)
        assert "(" in sitl.stderr() and "values loaded" in sitl.stderr()
        got = {}
        for name in ("WPNAV_SPEED", "GCS_TIMEOUT", "FENCE_ALT_MAX"):
            g.conn.mav.param_request_read_send(g.target, 1, name.encode(), -1)
            m = g.recv(("PARAM_VALUE",), 3.0, cond=lambda m, n=name: m.param_id == n)
            assert m is not None, name
            got[name] = m.param_value
        assert got == pytest.approx({"WPNAV_SPEED": 1.5, "GCS_TIMEOUT": 7.0, "FENCE_ALT_MAX": 30.0})

    (log_dir / "params.parm").write_text("WPNAV_SPEED,1.5\nWPNAV_SPEED oops\n")
    inst = lease_instance()
    try:
        p, left = run_in_group(_sitl_cmd(log_dir, inst), 120, cwd=REPO, env=ENV)
    finally:
        release_instance(inst)
    assert not left, f"processes left running after the refused start: {left}"
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("error: ")]
    assert p.returncode == 2, p.stderr
    assert "Traceback" not in p.stderr and errors, p.stderr
    assert any("params.parm:2" in ln and "not a number" in ln for ln in errors), errors
