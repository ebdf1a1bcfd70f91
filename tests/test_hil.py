"""The lockstep HIL link: codec against pymavlink byte for byte, PX4 simulator-API facts, garbage and truncated
bytes counted and dropped, lost peers reported within seconds by both processes.

Process tests take a free instance each (``sitl.launch.free_instance``: TCP 4660-4814, random, checked free), so
they run in parallel with other test files and other users; every child is killed in ``finally``."""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from autopilot import mavlink_hil as M  # noqa: E402
from autopilot.actuators import encode_controls  # noqa: E402
from autopilot.hil_link import HilLink  # noqa: E402
from autopilot.inputs import FlowSample, ImuSample, RangeSample, TiltSample, TruthSample  # noqa: E402
from sitl.launch import free_instance, release_instance  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def f32(v):
    return float(np.float32(v))


def _pm(sysid=1, compid=1):
    m = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return m


IMU = ImuSample(123456, (f32(0.1), f32(-0.2), f32(0.3)), (f32(0.01), f32(0.5), f32(-3.7)))
TRUTH = TruthSample(2000, (f32(1.5), f32(-2.25), f32(-3.1)), (f32(0.3), f32(-0.1), f32(0.05)),
                    (f32(0.99), f32(0.01), f32(-0.02), f32(0.1)), (f32(0.01), f32(0.02), f32(-0.03)))
FLOW = FlowSample(98000, 34000, f32(0.01), f32(-0.02), f32(0.001), f32(0.002), f32(0.003), 200, f32(3.2))
RANGE = RangeSample(20000, f32(3.27), 0.0, 40.0)
TILT = TiltSample(100000, f32(0.002), f32(-0.001), True)


# ---------------------------------------------------------------- codec == pymavlink, both ways
def _ours(adder, *args, sysid=1, compid=1):
    w = M.Writer(sysid, compid)
    adder(w, *args)
    return w.take()


CASES = [
    (M.add_hil_sensor, (IMU,), lambda m: m.hil_sensor_encode(IMU.t_us, *IMU.accel, *IMU.gyro, 0, 0, 0, 0, 0, 0, 0,
                                                            0x3F, 0)),
    (M.add_odometry, (TRUTH,), lambda m: m.odometry_encode(
        TRUTH.t_us, 1, 1, *TRUTH.position, list(TRUTH.quaternion), *TRUTH.velocity, *TRUTH.rates,
        [math.nan] + [0.0] * 20, [math.nan] + [0.0] * 20, 0, 0, 0)),
    (M.add_optical_flow, (FLOW,), lambda m: m.hil_optical_flow_encode(
        FLOW.t_us, 0, FLOW.integration_us, FLOW.flow_x, FLOW.flow_y, FLOW.gyro_x, FLOW.gyro_y, FLOW.gyro_z, 0,
        FLOW.quality, 0, FLOW.distance_m)),
    (M.add_distance_sensor, (RANGE,), lambda m: m.distance_sensor_encode(20, 0, 4000, 327, 0, 0, 25, 255)),
    (M.add_inclinometer, (TILT,), lambda m: m.debug_vect_encode(b"INCL", TILT.t_us, TILT.roll, TILT.pitch, 1.0)),
    (M.add_actuator_controls, (4000, encode_controls([0.1, 0.02, -0.03, 0.01], True), True),
     lambda m: m.hil_actuator_controls_encode(4000, encode_controls([0.1, 0.02, -0.03, 0.01], True), 129, 1)),
    (M.add_command_long, (511, 331.0, 2000.0), lambda m: m.command_long_encode(0, 0, 511, 0, 331.0, 2000.0, 0, 0, 0,
                                                                              0, 0)),
    (M.add_command_ack, (511, 2, 7, 1), lambda m: m.command_ack_encode(511, 2, 0, 0, 7, 1)),
]


@pytest.mark.parametrize("adder,args,ref", CASES, ids=lambda c: getattr(c, "__name__", ""))
def test_encoding_is_pymavlinks_byte_for_byte(adder, args, ref):
    m = _pm()
    expected = ref(m).pack(m)
    assert _ours(adder, *args) == expected
    # and pymavlink decodes ours (CRC, crc_extra, truncation all accepted)
    msg = _pm().parse_char(_ours(adder, *args))
    assert msg is not None and msg.get_msgId() == ref(_pm()).get_msgId()


def test_decoding_pymavlinks_frames():
    m = _pm(7, 200)
    data = b"".join(x.pack(m) for x in (CASES[0][2](m), CASES[1][2](m), CASES[2][2](m), CASES[3][2](m),
                                         CASES[4][2](m)))
    p = M.Parser()
    frames = p.feed(data)
    assert [f.msgid for f in frames] == [107, 331, 114, 132, 250]
    assert frames[0].sysid == 7 and frames[0].compid == 200
    fields, sid, t, imu = M.decode_hil_sensor(frames[0].payload)
    assert (fields, sid, t) == (0x3F, 0, IMU.t_us) and imu == IMU
    assert M.decode_odometry(frames[1].payload) == TRUTH
    assert M.decode_optical_flow(frames[2].payload) == FLOW
    assert M.decode_distance_sensor(frames[3].payload, RANGE.t_us) == RANGE
    assert M.decode_debug_vect(frames[4].payload) == (b"INCL", TILT)
    assert p.stats["frames"] == 5 and p.stats["garbage_bytes"] == 0


def test_range_no_return_is_uint16_max_and_nan():
    s = RangeSample(0, math.nan, 0.0, 40.0)
    fr = M.Parser().feed(_ours(M.add_distance_sensor, s))[0]
    v = M.DISTANCE_SENSOR.struct.unpack(fr.payload)
    assert v[3] == 0xFFFF and v[6] == 25          # current_distance unknown, orientation downward
    assert math.isnan(M.decode_distance_sensor(fr.payload, 0).distance_m)
    assert M.range_exact(RANGE) and M.range_exact(s)
    assert not M.range_exact(RangeSample(0, f32(3.2712), 0.0, 40.0))   # not whole cm: the link would round


def test_hil_sensor_spec_fields():
    """PX4 accepts a group only when all its bits are set: ACCEL = 0x7, GYRO = 0x38; id 0 moves the clock."""
    msg = _pm().parse_char(_ours(M.add_hil_sensor, IMU))
    assert msg.fields_updated & 0x7 == 0x7 and msg.fields_updated & 0x38 == 0x38
    assert msg.fields_updated & 0x1C0 == 0 and msg.fields_updated & 0x1A00 == 0   # no mag, no baro on Mars
    assert msg.id == 0 and msg.time_usec == IMU.t_us
    assert (msg.xacc, msg.zacc, msg.xgyro) == (IMU.accel[0], IMU.accel[2], IMU.gyro[0])   # FRD, float32-exact


def test_actuator_controls_spec():
    """mode 1 | 128 when armed, 1 disarmed with every control 0; flags bit 0 lockstep; servos in [-1, 1],
    rotor channels 4, 5 in [0, 1]."""
    from autopilot.actuators import COLL_MAX, COLL_MIN, CYC_MAX, DIFF_MAX

    armed = encode_controls([COLL_MAX, -CYC_MAX, 2 * CYC_MAX, DIFF_MAX / 2], True)
    msg = _pm().parse_char(_ours(M.add_actuator_controls, 10, armed, True))
    assert msg.mode == 129 and msg.flags & 1
    assert msg.controls[:6] == pytest.approx([1.0, -1.0, 1.0, 0.5, 1.0, 1.0])
    assert list(msg.controls[6:]) == [0.0] * 10
    assert encode_controls([COLL_MIN, 0, 0, 0], True)[0] == -1.0
    off = encode_controls([COLL_MAX, 0.1, 0.1, 0.1], False)
    msg = _pm().parse_char(_ours(M.add_actuator_controls, 12, off, False))
    assert msg.mode == 1 and list(msg.controls) == [0.0] * 16


# ---------------------------------------------------------------- malformed input
def _valid_stream(n):
    w = M.Writer(1, 1)
    for i in range(n):
        M.add_hil_sensor(w, IMU._replace(t_us=i))
        M.add_odometry(w, TRUTH._replace(t_us=i))
    return w.take()


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 7), st.binary(min_size=1, max_size=40)), max_size=8),
       st.lists(st.integers(1, 300), min_size=1, max_size=30), st.randoms(use_true_random=False))
def test_garbage_between_frames_is_counted_and_dropped(junk, cuts, rnd):
    """Garbage between frames, fed in arbitrary pieces: every valid frame comes out, the garbage is counted,
    nothing raises.  (Garbage made of whole false frames can only pass by a CRC collision: excluded.)"""
    frames = []
    w = M.Writer(1, 1)
    for i in range(8):
        M.add_hil_sensor(w, IMU._replace(t_us=i))
        frames.append(w.take())
    pieces = list(frames)
    inserted = 0
    for pos, blob in junk:
        blob = bytes(b for b in blob if b not in (M.MAGIC_V1, M.MAGIC_V2)) or b"\x00"
        pieces.insert(pos % (len(pieces) + 1), blob)
        inserted += len(blob)
    data = b"".join(pieces)
    p = M.Parser()
    out = []
    i = 0
    for c in cuts * 20:
        if i >= len(data):
            break
        out += p.feed(data[i:i + c])
        i += c
    out += p.feed(data[i:])
    assert [M.decode_hil_sensor(f.payload)[2] for f in out] == list(range(8))
    assert p.stats["garbage_bytes"] == inserted


def test_corrupted_and_truncated_frames():
    data = bytearray(_valid_stream(4))
    n1 = len(_valid_stream(1))
    data[n1 + 20] ^= 0xFF                     # corrupt the second tick's HIL_SENSOR payload
    p = M.Parser()
    out = p.feed(bytes(data[:-30]))           # and cut the last frame short
    ids = [(f.msgid, f.payload[:8]) for f in out]
    assert len(ids) == 6                      # 8 frames - 1 corrupted - 1 truncated (pending)
    assert p.stats["bad_crc"] >= 1 and p.pending() > 0
    out2 = p.feed(bytes(data[-30:]))          # the rest of the truncated frame arrives
    assert len(out2) == 1


def test_unknown_message_and_random_bytes_never_raise():
    rnd = random.Random(3)
    p = M.Parser()
    m = _pm()
    other = m.heartbeat_encode(6, 8, 0, 0, 4).pack(m) + m.sys_status_encode(0, 0, 0, 500, 12000, -1, -1, 0, 0, 0,
                                                                              0, 0, 0).pack(m)
    good = _valid_stream(2)
    blob = bytes(rnd.randrange(256) for _ in range(5000))
    out = p.feed(blob + other + good)
    assert [f.msgid for f in out][-4:] == [107, 331, 107, 331]
    assert p.stats["unknown_msgid"] >= 1       # SYS_STATUS is not on this link


def test_autopilot_link_counts_out_of_order_and_incomplete():
    a, b = socket.socketpair()
    try:
        link = HilLink()
        link.sock = a
        a.settimeout(2.0)
        w = M.Writer(1, 200)
        M.add_distance_sensor(w, RANGE._replace(t_us=4000))
        M.add_hil_sensor(w, IMU._replace(t_us=4000))
        M.add_hil_sensor(w, IMU._replace(t_us=2000))          # out of order: dropped
        w.add(M.HIL_SENSOR, 6000, *IMU.accel, *IMU.gyro, 0, 0, 0, 0, 0, 0, 0, 0x7, 0)   # no gyro: dropped
        w.add(M.HIL_SENSOR, 7000, *IMU.accel, *IMU.gyro, 0, 0, 0, 0, 0, 0, 0, 0x3F, 1)  # id 1: not the clock
        M.add_hil_sensor(w, IMU._replace(t_us=8000))
        b.sendall(w.take() + b"\x01\x02garbage")
        t1 = link.recv_tick()
        assert t1.t_us == 4000 and [type(s).__name__ for s in t1.samples] == ["ImuSample", "RangeSample"]
        t2 = link.recv_tick()
        assert t2.t_us == 8000 and len(t2.samples) == 1
        assert link.counts["out_of_order"] == 1 and link.counts["incomplete_imu"] == 1
        assert link.counts["other_imu_id"] == 1
        b.close()
        with pytest.raises(Exception, match="closed the link"):
            link.recv_tick()
        assert link.parser.stats["garbage_bytes"] >= 9
    finally:
        a.close()
        b.close()


def test_autopilot_link_ignores_a_rangefinder_not_looking_down_and_keeps_acks():
    """DISTANCE_SENSOR is height only with orientation 25 (downward): any other is counted and ignored."""
    a, b = socket.socketpair()
    try:
        link = HilLink()
        link.sock = a
        a.settimeout(2.0)
        w = M.Writer(1, 200)
        for orient in (0, 24, 25):
            v = list(M._distance_values(RANGE._replace(t_us=4000)))
            v[6] = orient
            w.add(M.DISTANCE_SENSOR, *v)
        M.add_command_ack(w, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED)
        M.add_hil_sensor(w, IMU._replace(t_us=4000))
        b.sendall(w.take())
        tick = link.recv_tick()
        ranges = [s for s in tick.samples if isinstance(s, RangeSample)]
        assert len(ranges) == 1 and ranges[0].distance_m == RANGE.distance_m
        assert link.counts["range_not_downward"] == 2
        assert link.acks == {M.MAV_CMD_SET_MESSAGE_INTERVAL: M.MAV_RESULT_DENIED}
        assert link.counts["unexpected_msg"] == 0
    finally:
        a.close()
        b.close()


def _simlink_pair(heartbeat_autopilot, requests):
    """A sitl SimLink on a free port and a client that sends ``requests`` (COMMAND_LONG params) then one
    HEARTBEAT; -> (link, client socket) once the link has accepted and greeted."""
    import threading

    from sitl.hil import SimLink

    inst = free_instance()
    link = SimLink(4560 + inst, accept_timeout_s=20.0, link_timeout_s=5.0)
    th = threading.Thread(target=link.accept, daemon=True)
    th.start()
    deadline = time.monotonic() + 20
    while True:
        c = socket.socket()
        try:
            c.connect(("127.0.0.1", 4560 + inst))
            break
        except OSError:
            c.close()
            assert time.monotonic() < deadline
            time.sleep(0.02)
    c.settimeout(5.0)
    w = M.Writer(1, 1)
    for cmd, *params in requests:
        M.add_command_long(w, cmd, *params)
    M.add_heartbeat(w, M.MAV_TYPE_COAXIAL, heartbeat_autopilot, 0, M.MAV_STATE_ACTIVE)
    c.sendall(w.take())
    th.join(10)
    assert not th.is_alive()
    return link, c, inst


def _ticks(link, c, n):
    """Send ticks 0..n-1 (t = 2 ms k); -> the client's frames, by message name, with time_usec where it has one."""
    from sitl.hil import SimLink  # noqa: F401

    for k in range(n):
        t = 2000 * k
        link.send_tick(k, [IMU._replace(t_us=t)], TRUTH._replace(t_us=t))
    p, out = M.Parser(), {}
    want = n
    while want:
        for f in p.feed(c.recv(65536)):
            name = M.MESSAGES[f.msgid].name
            val = M.COMMAND_ACK.struct.unpack(f.payload)[:2] if name == "COMMAND_ACK" else \
                M.MESSAGES[f.msgid].struct.unpack(f.payload)[0]
            out.setdefault(name, []).append(val)
            want -= name == "HIL_SENSOR"
    return out


def test_sitl_sends_truth_only_on_request_and_covers_pending_ticks():
    """Our autopilot's requests (before its heartbeat) apply from tick 0: ODOMETRY every tick, HIL_STATE_QUATERNION
    at the default 50 Hz; an unknown message is UNSUPPORTED.  A reply stamped t_j answers every pending tick up to
    t_j; one stamped after the last tick sent is dropped."""
    link, c, inst = _simlink_pair(M.MAV_AUTOPILOT_GENERIC, [(M.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 2000),
                                                            (M.MAV_CMD_SET_MESSAGE_INTERVAL, 115, 0),
                                                            (M.MAV_CMD_REQUEST_MESSAGE, 33)])
    try:
        got = _ticks(link, c, 12)
        assert got["ODOMETRY"] == [2000 * k for k in range(12)]
        assert got["HIL_STATE_QUATERNION"] == [0, 20000]
        assert got["COMMAND_ACK"] == [(511, 0), (511, 0), (512, M.MAV_RESULT_UNSUPPORTED)]
        assert not link.px4 and link.counts["requests_refused"] == 1
        w = M.Writer(1, 1)
        M.add_actuator_controls(w, 10 ** 9, [0.5] * 16, True)        # after every tick sent: dropped
        M.add_actuator_controls(w, 4000, [0.25] * 16, True)          # answers ticks 0, 2000 and 4000
        c.sendall(w.take())
        controls, armed, _ = link.recv_command(0)
        assert armed and controls[0] == 0.25 and link.counts["future_commands"] == 1
        assert link.recv_command(2000)[0][0] == 0.25 and link.recv_command(4000)[0][0] == 0.25
        assert link.counts["commands"] == 1 and link.counts["covered_ticks"] == 2
    finally:
        c.close()
        link.close()
        release_instance(inst)


def test_sitl_refuses_odometry_to_px4_and_holds_an_unanswered_tick():
    """PX4 (autopilot 12): ODOMETRY DENIED, never sent; HIL_STATE_QUATERNION at the 5 ms it asks (on the 2 ms tick
    grid); a tick it does not answer holds the last command after the step wait."""
    link, c, inst = _simlink_pair(M.MAV_AUTOPILOT_PX4, [(M.MAV_CMD_SET_MESSAGE_INTERVAL, 115, 5000),
                                                        (M.MAV_CMD_SET_MESSAGE_INTERVAL, 331, 2000)])
    try:
        assert link.px4
        got = _ticks(link, c, 12)
        assert "ODOMETRY" not in got and link.counts["odometry_sent"] == 0
        assert got["COMMAND_ACK"] == [(511, 0), (511, M.MAV_RESULT_DENIED)]
        assert got["HIL_STATE_QUATERNION"] == [0, 6000, 10000, 16000, 20000]
        t0 = time.monotonic()
        controls, armed, _ = link.recv_command(0)                    # nothing sent: held after the step wait
        assert time.monotonic() - t0 < 1.0 and not armed and link.counts["held_ticks"] == 1
    finally:
        c.close()
        link.close()
        release_instance(inst)


# ---------------------------------------------------------------- processes: lost peers
def _spawn(args):
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


class _Stderr:
    """Reads a child's stderr in a thread, noting when each line arrived (monotonic s)."""

    def __init__(self, proc):
        import threading

        self.lines: list[tuple[float, str]] = []
        self._t = threading.Thread(target=self._read, args=(proc,), daemon=True)
        self._t.start()

    def _read(self, proc):
        for line in proc.stderr:
            self.lines.append((time.monotonic(), line))

    def text(self) -> str:
        self._t.join(timeout=10)
        return "".join(line for _, line in self.lines)

    def first(self, needle: str) -> float:
        """When the first line containing ``needle`` arrived (inf: never)."""
        return next((t for t, line in self.lines if needle in line), math.inf)


def _readline(proc, timeout: float) -> str:
    """The child's next stderr line, waiting at most ``timeout`` s (the read runs in a thread: a child that
    never writes fails the test instead of hanging it; the thread ends when the test kills the child)."""
    import threading

    got: list[str] = []
    t = threading.Thread(target=lambda: got.append(proc.stderr.readline()), daemon=True)
    t.start()
    t.join(timeout)
    assert got, f"pid {proc.pid} wrote no line within {timeout:g} s"
    return got[0]


REPORT_S = 5.0        # a lost peer is reported (the error line printed) within this many wall s ...
EXIT_S = 15.0         # ... and the process has exited within this (interpreter teardown is slow on a loaded host)


def _kill(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=10)


def _serve_ticks(port, n_ticks, timeout=60.0):
    """A fake simulator: accept, send ``n_ticks`` ticks, answer-check each; returns the connection."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    srv.settimeout(timeout)
    conn, _ = srv.accept()
    srv.close()
    conn.settimeout(timeout)
    w, p = M.Writer(1, 200), M.Parser()
    answers = []
    for k in range(n_ticks):
        M.add_odometry(w, TRUTH._replace(t_us=2000 * k, position=(0.0, 0.0, -0.2)))
        M.add_hil_sensor(w, IMU._replace(t_us=2000 * k))
        conn.sendall(w.take())
        while True:
            frames = p.feed(conn.recv(65536))
            answers += [f for f in frames if f.msgid == M.HIL_ACTUATOR_CONTROLS.msgid]
            if len(answers) > k:
                break
    return conn, answers


def test_autopilot_reports_a_vanished_simulator():
    """The simulator goes away mid-run (connection closed without the end-of-run heartbeat): the autopilot
    says so and exits 1 within seconds; its answers followed the spec (lockstep flag, time_usec, disarmed)."""
    inst = free_instance()
    ap = _spawn(["-m", "autopilot", "--instance", str(inst), "--link-timeout", "2"])
    try:
        conn, answers = _serve_ticks(4560 + inst, 20)
        assert [M.decode_actuator_controls(f.payload)[0] for f in answers] == [2000 * k for k in range(20)]
        t, flags, controls, mode = M.decode_actuator_controls(answers[-1].payload)
        assert flags & 1 and not mode & 128 and list(controls) == [0.0] * 16   # sits disarmed
        err = _Stderr(ap)
        t0 = time.monotonic()
        conn.close()
        ap.wait(timeout=EXIT_S + 5)
        dt = time.monotonic() - t0
        text = err.text()
        assert ap.returncode == 1 and dt < EXIT_S
        assert err.first("error: autopilot") - t0 < REPORT_S
        assert "link" in text.splitlines()[-1] and "error: autopilot: simulator closed the link" in text
    finally:
        _kill(ap)


def test_autopilot_reports_a_silent_simulator():
    inst = free_instance()
    ap = _spawn(["-m", "autopilot", "--instance", str(inst), "--link-timeout", "1.5"])
    try:
        conn, _ = _serve_ticks(4560 + inst, 5)
        err = _Stderr(ap)
        t0 = time.monotonic()
        ap.wait(timeout=EXIT_S + 5)
        assert ap.returncode == 1 and time.monotonic() - t0 < EXIT_S
        assert 1.5 <= err.first("error: autopilot: simulator silent for 1.5 s") - t0 < REPORT_S
        conn.close()
    finally:
        _kill(ap)


def test_sitl_reports_a_vanished_autopilot_and_counts_garbage():
    """A fake autopilot answers a few ticks (with garbage and a stale answer in between), then drops the
    connection: the sitl process counts what it dropped, reports the lost link and exits 1 within seconds."""
    inst = free_instance()
    sim = _spawn(["-m", "sitl.hil", "--instance", str(inst), "--speedup", "0", "--link-timeout", "2",
                  "--accept-timeout", "60"])
    s = None
    try:
        deadline = time.monotonic() + 60
        while True:
            s = socket.socket()
            try:
                s.connect(("127.0.0.1", 4560 + inst))
                break
            except OSError:
                s.close()
                assert time.monotonic() < deadline and sim.poll() is None
                time.sleep(0.1)
        s.settimeout(20)
        w, p = M.Writer(1, 1), M.Parser()
        M.add_heartbeat(w, M.MAV_TYPE_COAXIAL, M.MAV_AUTOPILOT_GENERIC, 0, M.MAV_STATE_ACTIVE)
        s.sendall(w.take())                   # the simulator sends nothing before the peer's first heartbeat
        ticks = 0
        while ticks < 30:
            for f in p.feed(s.recv(65536)):
                if f.msgid == M.HIL_SENSOR.msgid:
                    fields, sid, t_us, _ = M.decode_hil_sensor(f.payload)
                    assert fields == 0x3F and sid == 0 and t_us == 2000 * ticks
                    if ticks == 10:
                        s.sendall(b"\xfd\x09garbage!!")
                        M.add_actuator_controls(w, t_us - 2000, [0.0] * 16, False)   # stale: dropped
                    M.add_actuator_controls(w, t_us, [0.0] * 16, False)
                    s.sendall(w.take())
                    ticks += 1
        rd = _Stderr(sim)
        t0 = time.monotonic()
        s.close()
        sim.wait(timeout=EXIT_S + 5)
        err = rd.text()
        assert sim.returncode == 1 and time.monotonic() - t0 < EXIT_S
        assert rd.first("error: sitl: autopilot closed the link") - t0 < REPORT_S
        assert '"stale_commands": 1' in err and '"garbage_bytes": 0' not in err
    finally:
        if s is not None:
            s.close()
        _kill(sim)


def _connect(port, proc, timeout=120.0):
    deadline = time.monotonic() + timeout
    while True:
        s = socket.socket()
        try:
            s.connect(("127.0.0.1", port))
            return s
        except OSError:
            s.close()
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)


def _double_signal(proc) -> None:
    """Ctrl-C to the process group, then the launcher's SIGTERM, back to back."""
    os.kill(proc.pid, signal.SIGINT)
    os.kill(proc.pid, signal.SIGTERM)


def _one_quiet_line(err: str, who: str) -> None:
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "race condition" not in err, err
    assert sum(line.startswith(f"{who}: interrupted") for line in err.splitlines()) == 1, err


def test_sitl_ctrl_c_then_sigterm_mid_flight_one_line_and_a_complete_record(tmp_path):
    """The sitl stops once (exit 130), prints its one summary line and no traceback, and its flight record is
    whole (every tlog record parses) when Ctrl-C and then mars-sitl's SIGTERM arrive mid-flight."""
    inst = free_instance()
    sim = _spawn(["-m", "sitl.hil", "--instance", str(inst), "--speedup", "0", "--log", str(tmp_path),
                  "--accept-timeout", "120"])
    s = None
    try:
        s = _connect(4560 + inst, sim)
        s.settimeout(20)
        w, p = M.Writer(1, 1), M.Parser()
        M.add_heartbeat(w, M.MAV_TYPE_COAXIAL, M.MAV_AUTOPILOT_GENERIC, 0, M.MAV_STATE_ACTIVE)
        s.sendall(w.take())
        ticks = 0
        while True:                              # answer every tick until the sitl closes
            data = s.recv(65536)
            if not data:
                break
            for f in p.feed(data):
                if f.msgid == M.HIL_SENSOR.msgid:
                    M.add_actuator_controls(w, M.decode_hil_sensor(f.payload)[2], [0.0] * 16, False)
                    ticks += 1
                    if ticks == 300:
                        _double_signal(sim)
            try:
                s.sendall(w.take())
            except OSError:
                break
        _o, err = sim.communicate(timeout=EXIT_S + 5)
        assert sim.returncode == 130, err
        _one_quiet_line(err, "sitl")
        # walk the tlog record by record (8-byte stamp, then one whole frame): a byte-scanning parser can take a
        # 0xFD inside the last stamp for the start of a frame and report bytes "pending" in a whole file
        data = (tmp_path / "flight.tlog").read_bytes()
        i = n_sensor = n_truth = 0
        while i < len(data):
            f = i + 8
            assert data[f] in (M.MAGIC_V2, M.MAGIC_V1), f"record at {i}: no frame after its stamp"
            total = 12 + data[f + 1] + (13 if data[f + 2] & 1 else 0) if data[f] == M.MAGIC_V2 else 8 + data[f + 1]
            frames = M.Parser().feed(data[f:f + total])
            assert len(frames) == 1, f"record at {i}: not one whole frame"
            n_sensor += frames[0].msgid == M.HIL_SENSOR.msgid
            n_truth += frames[0].msgid == M.ODOMETRY.msgid
            i = f + total
        assert i == len(data) and n_sensor >= 300
        # the truth (ODOMETRY) is kept every 10th tick, 50 Hz, though this peer never asked for it
        assert abs(n_truth - n_sensor / 10) <= 1, (n_truth, n_sensor)
    finally:
        if s is not None:
            s.close()
        _kill(sim)
        release_instance(inst)


@pytest.mark.slow
def test_autopilot_ctrl_c_then_sigterm_mid_flight_one_line():
    """The same for the autopilot: exit 130, one summary line, no traceback (the close and the record finish)."""
    inst = free_instance()
    ap = _spawn(["-m", "autopilot", "--instance", str(inst), "--connect-timeout", "120"])
    conn = None
    try:
        conn, answers = _serve_ticks(4560 + inst, 300, timeout=120.0)
        _double_signal(ap)
        conn.settimeout(20)
        while conn.recv(65536):                  # its POWEROFF heartbeat, then its close
            pass
        _o, err = ap.communicate(timeout=EXIT_S + 5)
        assert ap.returncode == 130, err
        _one_quiet_line(err, "autopilot")
    finally:
        if conn is not None:
            conn.close()
        _kill(ap)
        release_instance(inst)


@pytest.mark.slow
def test_killing_the_sitl_process_stops_the_autopilot():
    """Both real processes; SIGKILL the simulator mid-flight: the autopilot reports the lost link, exit 1."""
    inst = free_instance()
    sim = _spawn(["-m", "sitl.hil", "--instance", str(inst), "--speedup", "1"])
    ap = _spawn(["-m", "autopilot", "--instance", str(inst), "--check", "hover", "--link-timeout", "3"])
    try:
        line = _readline(ap, 60)               # "autopilot: instance 44 ... on tcp:..." once connected
        assert f"autopilot: instance {inst}" in line, line
        time.sleep(1.0)
        assert ap.poll() is None
        rd = _Stderr(ap)
        t0 = time.monotonic()
        sim.kill()
        ap.wait(timeout=EXIT_S + 5)
        err = rd.text()
        assert ap.returncode == 1 and time.monotonic() - t0 < EXIT_S
        assert rd.first("error: autopilot: simulator closed the link") - t0 < REPORT_S
        assert "link" in err
    finally:
        _kill(ap, sim)


@pytest.mark.slow
def test_killing_the_autopilot_process_stops_the_sitl():
    """The reverse: SIGKILL the autopilot mid-flight: the sitl process reports the lost link, exit 1."""
    inst = free_instance()
    sim = _spawn(["-m", "sitl.hil", "--instance", str(inst), "--speedup", "1", "--link-timeout", "3"])
    ap = _spawn(["-m", "autopilot", "--instance", str(inst), "--check", "hover"])
    try:
        line = _readline(ap, 60)
        assert f"autopilot: instance {inst}" in line, line
        time.sleep(1.0)
        assert sim.poll() is None
        rd = _Stderr(sim)
        t0 = time.monotonic()
        ap.kill()
        sim.wait(timeout=EXIT_S + 5)
        err = rd.text()
        assert sim.returncode == 1 and time.monotonic() - t0 < EXIT_S
        assert rd.first("error: sitl: autopilot closed the link") - t0 < REPORT_S, err
    finally:
        _kill(ap, sim)
