"""Persistence (issue 14 item 6): the parameter table and the stored missions (mission, fence, rally) survive
``kill -9`` at any point of a write, and a truncated or corrupt file at start is refused with one line and the
last good copy (``FILE.bak``) used (``autopilot/persist.py``, ``ParamStore.save/load``)."""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os
import random
import select
import signal
import time
import types
import zlib
from pathlib import Path

import pytest
from test_gcs_endpoint_harness import Rig
from test_gcs_endpoint_mission import MISSION, upload, wp

from autopilot import persist
from autopilot.__main__ import mission_file
from autopilot.geodesy import JEZERO_HOME, Home
from autopilot.navigation import mission as M
from autopilot.navigation.params import NavParams
from autopilot.params import ParamFileError, vehicle_param_store
from autopilot.vehicle_api import MissionItem

HOME = Home(*JEZERO_HOME)
KILLS = int(os.environ.get("MARS_PERSIST_KILLS", "200"))   # more for a longer soak
SEED = 14_6


# ---- one version k of everything the child writes ---------------------------------------------------------

def param_version(k: int) -> dict[str, float]:
    return {"BATT_CAPACITY": 50.0 + k, "WPNAV_SPEED": 1.0 + k % 2}


def mission_version(k: int) -> dict[int, list[MissionItem]]:
    lat, lon, _ = HOME.to_geodetic(10.0, 0.0, 0.0)
    x, y = round(lat * 1e7), round(lon * 1e7)
    mission = [MissionItem(0, 3, M.NAV_TAKEOFF, z=3.0),
               MissionItem(1, 3, M.NAV_WAYPOINT, param1=float(k), x=x, y=y, z=4.0 + k % 2)]
    if k % 2:
        mission.append(MissionItem(2, 3, M.NAV_LAND, x=x, y=y))
    fence = [MissionItem(0, 3, M.FENCE_CIRCLE_IN, param1=100.0 + k % 2, x=round(HOME.lat_deg * 1e7),
                         y=round(HOME.lon_deg * 1e7), mission_type=1)]
    rally = [MissionItem(0, 3, M.RALLY_POINT, x=x, y=y, z=5.0 + k % 2, mission_type=2)]
    return {0: mission, 1: fence, 2: rally}


def _validate(item):
    return M.validate_item(item, HOME, NavParams())


def _child(d: Path, w: int) -> None:
    """A restarted vehicle: load both files through the real code path, then save versions k, k+1, ... for
    ever, announcing each k on the pipe before writing it."""
    try:
        log = io.StringIO()
        store = vehicle_param_store()
        n = persist.load_params(store, d / "params.parm", log=log)
        mf = persist.MissionFile(d / "mission.json", log=log)
        missions = mf.load(_validate)
        kp = int(store.get("BATT_CAPACITY") - 50) if n else -1
        km = int(missions[0][1].param1) if missions[0] else -1
        os.write(w, f"start {kp} {km} {len(log.getvalue().splitlines())}\n".encode())
        k = max(kp, km) + 1
        while True:
            os.write(w, f"p {k}\n".encode())
            for name, value in param_version(k).items():
                assert store.set(name, value, save=False).ok
            store.save(store.path)
            os.write(w, f"m {k}\n".encode())
            mf.save(mission_version(k))
            k += 1
    finally:
        os._exit(3)


def _read_all(r: int) -> str:
    out = b""
    while True:
        chunk = os.read(r, 65536)
        if not chunk:
            return out.decode()
        out += chunk


@functools.lru_cache(maxsize=8)
def _param_values(k: int) -> tuple[str, ...]:
    fresh = vehicle_param_store()
    for name, value in param_version(k).items():
        assert fresh.set(name, value, save=False).ok
    return tuple(f"{fresh.get(i):.9g}" for i in range(len(fresh)))


def _param_k(path: Path) -> int:
    """The version k held by a parameter file (every other value at its default), by a fresh table's load."""
    s = vehicle_param_store()
    s.load(path, missing_ok=False)
    k = int(s.get("BATT_CAPACITY") - 50)
    assert tuple(f"{s.get(i):.9g}" for i in range(len(s))) == _param_values(k), path
    return k


def _mission_k(path: Path) -> int:
    got = persist.decode_missions(path.read_bytes(), str(path))
    k = int(got[0][1].param1)
    assert got == mission_version(k), path
    return k


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_200_kills_mid_write_leave_every_file_old_or_new(tmp_path):
    """A forked child loops set/save of the parameters and the missions; SIGKILL at seeded random moments, 200
    times, restarting each time (load, then go on from the newer version): every file parses and is the
    version being written to it or the one before (its .bak: the one before or the one before that), and no
    restart ever needs the .bak."""
    rng = random.Random(SEED)
    bad, fallbacks, mids, inside = [], 0, 0, 0
    files = {"p": (tmp_path / "params.parm", _param_k), "m": (tmp_path / "mission.json", _mission_k)}
    disk = {"p": (-1, -1), "m": (-1, -1)}      # (file, .bak) versions seen after the last kill (-1: none)
    trace: list[list[str]] = []
    written = 0
    _param_values(0)              # imports and first-use costs paid once, before the forks
    _validate(mission_version(0)[0][0])
    t0 = time.perf_counter()
    for i in range(KILLS):
        r, w = os.pipe()
        pid = os.fork()
        if pid == 0:              # pragma: no cover - the child
            os.close(r)
            _child(tmp_path, w)
        os.close(w)
        ready, _, _ = select.select([r], [], [], 10.0)
        assert ready, "child did not start"
        time.sleep(rng.uniform(0.0, 0.012))
        os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        assert os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL, f"child ended by itself ({status})"
        lines = _read_all(r).splitlines()
        os.close(r)
        trace.append(lines)
        assert lines and lines[0].startswith("start "), lines
        _, kp, km, msgs = lines[0].split()
        fallbacks += int(msgs)
        assert (int(kp), int(km)) == (disk["p"][0], disk["m"][0]), (i, trace[-3:], disk)   # restart loaded them
        mids += len(lines) > 1
        inside += any(tmp_path.glob(".*.tmp"))               # killed inside a write (its temporary left)
        for f, (path, read) in files.items():
            # a save of v over (file m, .bak b) goes (m, b) -> (v, b) -> (v, m): with S = b, m, then the
            # versions announced since the restart, the file is S[-1] or S[-2] and the .bak S[-2] or S[-3]
            b0, m0 = disk[f][1], disk[f][0]
            announced = [int(ln.split()[1]) for ln in lines[1:] if ln.split()[0] == f]
            written += len(announced)
            seq = ([b0] if m0 < 0 else [b0, m0]) + announced
            ok_main = set(seq[-2:]) if announced else {m0}
            ok_bak = set(seq[-3:-1]) if announced else {b0}
            seen = []
            for p, ok in ((path, ok_main), (persist.bak_path(path), ok_bak)):
                if not p.exists():
                    seen.append(-1)
                    if -1 not in ok:
                        bad.append((i, p.name, f"missing, expected one of {sorted(ok)}"))
                    continue
                try:
                    v = read(p)
                except (ParamFileError, persist.PersistError, AssertionError) as exc:
                    bad.append((i, p.name, str(exc)[:300]))
                    seen.append(-2)
                    continue
                seen.append(v)
                if v not in ok:
                    bad.append((i, p.name, f"version {v}, expected one of {sorted(ok)}"))
            disk[f] = (seen[0], seen[1])
        assert not bad, (trace[-3:], bad[:3])
    elapsed = time.perf_counter() - t0
    last = max(disk["p"][0], disk["m"][0])
    print(f"\n{KILLS} kills in {elapsed:.1f} s, {written} saves begun, {last + 1} versions, {mids} kills mid-loop, {inside} inside a write, "
          f"corrupt or unexpected files: {len(bad)}, restarts that needed the .bak: {fallbacks}")
    assert not bad, bad[:5]
    assert fallbacks == 0
    assert last > KILLS // 2, "the child wrote too few versions to test anything"
    assert mids > KILLS // 2 and inside > KILLS // 10


# ---- corrupt or truncated files at start ----------------------------------------------------------------

def _two_param_versions(d: Path):
    s = vehicle_param_store()
    path = d / "params.parm"
    s.load(path)
    assert s.set("WPNAV_SPEED", 1.5).ok            # version 1 (no .bak yet)
    assert s.set("WPNAV_SPEED", 2.5).ok            # version 2, version 1 kept as .bak
    return path


def _param_damage(text: str):
    b = text.encode()
    return {"empty": b"", "header-only": b.split(b"\n")[0] + b"\n", "half": b[: len(b) // 2],
            "last-newline": b[:-1], "no-end-line": b[: b.rindex(b"# end")],
            "end-line-cut": b[:-8], "garbage": b"\xff\x00\x17" * 40,
            "bad-value": b.replace(b"WPNAV_SPEED,2.5", b"WPNAV_SPEED,2.5x"),
            "line-lost": b.replace(b"WPNAV_SPEED,2.5\n", b"")}


@pytest.mark.parametrize("damage", list(_param_damage("x\n# end").keys()))
def test_damaged_parameter_file_falls_back_to_the_last_good_copy(tmp_path, damage):
    path = _two_param_versions(tmp_path)
    assert "WPNAV_SPEED,1.5\n" in persist.bak_path(path).read_text()
    path.write_bytes(_param_damage(path.read_text())[damage])
    log = io.StringIO()
    s = vehicle_param_store()
    persist.load_params(s, path, log=log)
    msg = log.getvalue().splitlines()
    assert len(msg) == 1 and str(path) in msg[0] and "last good copy" in msg[0], msg
    assert s.get("WPNAV_SPEED") == 1.5 and s.path == path
    bak = persist.bak_path(path).read_bytes()
    assert s.set("WPNAV_SPEED", 3.0).ok                     # saved to the file, the good .bak kept
    assert persist.bak_path(path).read_bytes() == bak
    assert vehicle_param_store().load(path) and "WPNAV_SPEED,3\n" in path.read_text()
    assert s.set("WPNAV_SPEED", 3.5).ok                     # now the file is good: it becomes the .bak
    assert "WPNAV_SPEED,3\n" in persist.bak_path(path).read_text()


def test_damaged_parameter_file_without_a_good_copy_is_the_one_line_error(tmp_path):
    path = _two_param_versions(tmp_path)
    text = path.read_bytes()
    path.write_bytes(text[: len(text) // 3])
    persist.bak_path(path).write_bytes(text[:10])
    log = io.StringIO()
    with pytest.raises(ParamFileError, match="truncated"):
        persist.load_params(vehicle_param_store(), path, log=log)
    assert len(log.getvalue().splitlines()) == 1 and "backup is refused too" in log.getvalue()
    persist.bak_path(path).unlink()
    with pytest.raises(ParamFileError, match="truncated"):
        persist.load_params(vehicle_param_store(), path, log=log)


def test_hand_written_and_hand_edited_parameter_files_still_load(tmp_path):
    path = _two_param_versions(tmp_path)
    path.write_text(path.read_text().replace("WPNAV_SPEED,2.5\n", "WPNAV_SPEED,1.75\n"))   # a value edited
    s = vehicle_param_store()
    persist.load_params(s, path)
    assert s.get("WPNAV_SPEED") == 1.75
    (tmp_path / "mav.parm").write_text("# saved by MAVProxy\nWPNAV_SPEED 1.25\n")         # no header: as is
    s = vehicle_param_store()
    assert persist.load_params(s, tmp_path / "mav.parm") == 1 and s.get("WPNAV_SPEED") == 1.25


def test_leftover_temporaries_are_removed_at_start(tmp_path):
    path = _two_param_versions(tmp_path)
    (tmp_path / ".params.parm.abc123.tmp").write_bytes(b"half a write")
    (tmp_path / ".params.parm.bak.xyz.tmp").write_bytes(b"")
    persist.load_params(vehicle_param_store(), path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.parm", "params.parm.bak"]


def _two_mission_versions(d: Path) -> persist.MissionFile:
    mf = persist.MissionFile(d / "mission.json")
    mf.save(mission_version(1))
    mf.save(mission_version(2))
    return mf


def _recrc(doc: dict) -> bytes:
    doc["crc32"] = f"0x{zlib.crc32(json.dumps(doc['missions'], sort_keys=True, separators=(',', ':')).encode()):08x}"
    return json.dumps(doc).encode()


def _mission_damage(b: bytes) -> dict[str, bytes]:
    doc = json.loads(b)
    out = {f"cut-{n}": b[:n] for n in (0, 1, len(b) // 3, len(b) // 2, len(b) - 3)}
    out["flipped-digit"] = b.replace(b'"z": 4.0', b'"z": 5.0', 1)
    out["garbage"] = bytes(range(256))
    out["version"] = json.dumps(dict(doc, version=99)).encode()
    high = json.loads(b)
    high["missions"]["0"][1]["z"] = 1e6                       # checksum right, refused by validate_item
    out["invalid-item"] = _recrc(high)
    seq = json.loads(b)
    seq["missions"]["0"][1]["seq"] = 7
    out["bad-seq"] = _recrc(seq)
    field = json.loads(b)
    del field["missions"]["2"][0]["z"]
    out["missing-field"] = _recrc(field)
    return out


@pytest.mark.parametrize("damage", list(_mission_damage(persist.encode_missions(mission_version(2))).keys()))
def test_damaged_mission_file_falls_back_to_the_last_good_copy(tmp_path, damage):
    mf = _two_mission_versions(tmp_path)
    mf.path.write_bytes(_mission_damage(mf.path.read_bytes())[damage])
    log = io.StringIO()
    mf2 = persist.MissionFile(mf.path, log=log)
    assert mf2.load(_validate) == mission_version(1)
    msg = log.getvalue().splitlines()
    assert len(msg) == 1 and "last good copy" in msg[0] and str(mf.path) in msg[0], msg
    bak = persist.bak_path(mf.path).read_bytes()
    mf2.save(mission_version(3))                         # the bad file is not rotated into the .bak
    assert persist.bak_path(mf.path).read_bytes() == bak
    mf2.save(mission_version(4))
    assert persist.decode_missions(persist.bak_path(mf.path).read_bytes()) == mission_version(3)


def test_damaged_mission_file_without_a_good_copy_starts_with_no_mission(tmp_path):
    mf = _two_mission_versions(tmp_path)
    data = mf.path.read_bytes()
    mf.path.write_bytes(data[:40])
    persist.bak_path(mf.path).write_bytes(data[:-40])
    log = io.StringIO()
    assert persist.MissionFile(mf.path, log=log).load(_validate) == {0: [], 1: [], 2: []}
    msg = log.getvalue().splitlines()
    assert len(msg) == 1 and "starting with no mission" in msg[0], msg
    assert persist.MissionFile(tmp_path / "none.json", log=log).load(_validate) == {0: [], 1: [], 2: []}
    assert len(log.getvalue().splitlines()) == 1          # no file at all is not a complaint


# ---- restart: what was uploaded downloads back ------------------------------------------------------------

def _navigator():
    from autopilot.navigation.navigator import Navigator
    return Navigator(types.SimpleNamespace(), home=HOME)


def _stored(nav) -> dict[int, list[str]]:
    """The navigator's three stored lists, comparable with NaN fields (repr)."""
    return {t: [repr(dataclasses.astuple(it)) for it in nav.mission(t)] for t in (0, 1, 2)}


def _download(rig: Rig, mission_type: int) -> list[str]:
    rig.mav.mission_request_list_send(1, 1, mission_type)
    n = rig.wait("MISSION_COUNT").count
    out = []
    for seq in range(n):
        rig.mav.mission_request_int_send(1, 1, seq, mission_type)
        m = rig.wait("MISSION_ITEM_INT")
        out.append(repr((m.seq, m.frame, m.command, m.autocontinue, m.param1, m.param2, m.param3, m.param4,
                         m.x, m.y, m.z, m.mission_type)))
    rig.mav.mission_ack_send(1, 1, 0, mission_type)
    return out


def test_uploaded_missions_download_back_after_a_restart(tmp_path):
    path = tmp_path / "mission.json"
    fence = [wp(0, 0, 0, 0, cmd=M.FENCE_CIRCLE_IN, mission_type=1)]
    fence[0]["param1"] = 80.0
    rally = [wp(0, 5, 5, 6, cmd=M.RALLY_POINT, mission_type=2)]
    nav = _navigator()
    mf = persist.attach_missions(nav, path)
    with Rig(nav=nav) as rig:
        for items, mt in ((MISSION, 0), (fence, 1), (rally, 2)):
            assert [m.type for m in upload(rig, items, mt) if m.get_type() == "MISSION_ACK"] == [0]
        before = {mt: _download(rig, mt) for mt in (0, 1, 2)}
        bad = [dict(it) for it in MISSION]
        bad[2]["command"] = 31000                          # refused: the file keeps the old mission
        upload(rig, bad, 0)
    assert mf.saves == 3 and [len(before[t]) for t in (0, 1, 2)] == [6, 1, 1]
    nav2 = _navigator()                                    # the autopilot restarted
    persist.attach_missions(nav2, path)
    assert _stored(nav2) == _stored(nav)
    with Rig(nav=nav2) as rig:
        assert {mt: _download(rig, mt) for mt in (0, 1, 2)} == before
        rig.mav.mission_clear_all_send(1, 1, 0)           # a clear is stored too
        assert rig.wait("MISSION_ACK").type == 0
    nav3 = _navigator()
    persist.attach_missions(nav3, path)
    assert _stored(nav3) == {0: [], 1: _stored(nav)[1], 2: _stored(nav)[2]}


def test_mission_file_lives_beside_the_parameters():
    a = types.SimpleNamespace(params=None, log="/x/run")
    assert mission_file(a) == "/x/run/mission.json"
    assert mission_file(types.SimpleNamespace(params="/y/v1.parm", log="/x")) == "/y/v1.mission.json"
    assert mission_file(types.SimpleNamespace(params=None, log=None)) is None


def test_saved_files_keep_their_permissions(tmp_path):
    path = _two_param_versions(tmp_path)
    mask = os.umask(0o022)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask          # not mkstemp's private 0600
    path.chmod(0o640)
    s = vehicle_param_store()
    persist.load_params(s, path)
    assert s.set("WPNAV_SPEED", 1.0).ok and path.stat().st_mode & 0o777 == 0o640


def test_the_autopilot_process_wiring_restores_and_saves_missions(tmp_path):
    """``autopilot.__main__``: make_store loads the parameters through load_params (.bak fallback) and make_gcs
    restores the mission file into the navigator and saves it on every accepted change."""
    from autopilot.__main__ import make_gcs, make_store
    from autopilot.control.registry import make_controller
    from autopilot.control.tuning_defaults import default_gains
    from autopilot.hil_link import build_core
    from autopilot.hover_model import HoverModel

    args = types.SimpleNamespace(controller="nonlinear", vehicle="ingenuity", params=None, log=str(tmp_path))
    model = HoverModel.load(args.vehicle)

    def vehicle():
        store = make_store(args, default_gains(args.controller, args.vehicle))
        core = build_core(model, make_controller(args.controller, model, store.instance("gains")), None, "ekf",
                          ekf_params=store.instance("ekf"))
        return make_gcs("udpin:127.0.0.1:0", core, 48, HOME, store,
                        lambda g: make_controller(args.controller, model, g), missions=mission_file(args))

    gcs, nav = vehicle()
    try:
        assert nav.set_mission(mission_version(5)[0], 0).code == 0
        assert nav.set_mission(mission_version(5)[1], 1).code == 0
    finally:
        gcs.close()
    assert persist.decode_missions((tmp_path / "mission.json").read_bytes())[0] == mission_version(5)[0]
    gcs, nav = vehicle()                                   # restarted
    try:
        assert nav.mission(0) == mission_version(5)[0] and nav.mission(1) == mission_version(5)[1]
    finally:
        gcs.close()


def test_a_hand_written_bad_parameter_file_is_the_error_not_damage(tmp_path):
    """No header line: written by the user (or MAVProxy), so a bad line is their mistake, reported (exit 2 at
    the process level), not replaced by the .bak."""
    path = _two_param_versions(tmp_path)
    path.write_text("WPNAV_SPEED,1.5\nWPNAV_SPEED oops\n")
    log = io.StringIO()
    with pytest.raises(ParamFileError, match=r"params.parm:2: WPNAV_SPEED: 'oops' is not a number"):
        persist.load_params(vehicle_param_store(), path, log=log)
    assert log.getvalue() == ""
