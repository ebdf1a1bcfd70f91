"""Interoperability with the real peers of the simulator link, played by stand-ins that behave as the sheet
(``../shared/reference/px4-simulator-api.md``) says PX4 and Gazebo do.

- PX4's SimulatorMavlink against ``sitl.hil``: a TCP client of 4560 + N that sends one HEARTBEAT (autopilot 12)
  and SET_MESSAGE_INTERVAL(HIL_STATE_QUATERNION, 5000 us) on connect, then answers once per "actuator update"
  (every 2nd or 3rd HIL_SENSOR with id 0) with HIL_ACTUATOR_CONTROLS stamped with the *latest* HIL_SENSOR time
  it has seen.  The sitl flies the whole run, and sends it no ODOMETRY (PX4 would take it as external vision).
- Gazebo's plugin against our autopilot: a TCP server on 4560 + N, sysid 1 / compid 200, no heartbeat, 250 Hz
  steps of HIL_SENSOR + HIL_STATE_QUATERNION (no ODOMETRY), each step waiting for the answer to the previous
  HIL_SENSOR, and a DISTANCE_SENSOR that does not look down (orientation 0).  On truth feedback our autopilot
  stops with one line naming ODOMETRY; on its filter it flies on and ignores (counts) the rangefinder.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from autopilot import mavlink_hil as M
from sitl.launch import free_instance, release_instance

REPO = Path(__file__).resolve().parent.parent
TIMEOUT_S = 90.0          # wall s any one wait may take on a loaded 2-core machine ...
START_S = 240.0           # ... and a process start-up (a cold numba cache compiles every kernel first)


def _spawn(args):
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _kill(*procs):
    for p in procs:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=10)


# ---------------------------------------------------------------- PX4 stand-in (drives sitl.hil)
class Px4StandIn:
    """PX4's simulator module as the sheet describes it (TCP client; one heartbeat; HSQ requested; one answer
    per actuator update, stamped with the latest id-0 HIL_SENSOR time)."""

    def __init__(self, port: int, every: int, sysid: int = 1):
        self.port, self.every = port, every
        self.w, self.p = M.Writer(sysid, 1), M.Parser()
        self.received: dict[str, int] = {}
        self.sensor_times: list[int] = []
        self.replies: list[int] = []
        self.hsq_times: list[int] = []
        self.ended = False

    def connect(self, sim) -> socket.socket:
        deadline = time.monotonic() + START_S
        while True:
            s = socket.socket()
            try:
                s.connect(("127.0.0.1", self.port))
                break
            except OSError:
                s.close()
                assert sim.poll() is None, "the sitl exited before accepting"
                assert time.monotonic() < deadline, "the sitl never accepted"
                time.sleep(0.05)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.settimeout(TIMEOUT_S)
        M.add_heartbeat(self.w, M.MAV_TYPE_COAXIAL, M.MAV_AUTOPILOT_PX4, 0, M.MAV_STATE_ACTIVE)
        s.sendall(self.w.take())                 # the sender thread's one heartbeat ...
        M.add_command_long(self.w, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.HIL_STATE_QUATERNION.msgid, 5000)
        s.sendall(self.w.take())                 # ... then the receive thread's request for ground truth
        return s

    def fly(self, s: socket.socket) -> None:
        pending = 0
        while not self.ended:
            data = s.recv(65536)
            if not data:
                return
            for fr in self.p.feed(data):
                name = M.MESSAGES[fr.msgid].name
                self.received[name] = self.received.get(name, 0) + 1
                if fr.msgid == M.HIL_SENSOR.msgid:
                    fields, sid, t_us, _imu = M.decode_hil_sensor(fr.payload)
                    if sid != 0 or fields & 0x3F != 0x3F:
                        continue
                    assert not self.sensor_times or t_us > self.sensor_times[-1]
                    self.sensor_times.append(t_us)
                    pending += 1
                    if pending == self.every:       # an actuator update: answer with the latest time seen
                        pending = 0
                        M.add_actuator_controls(self.w, t_us, [0.0] * 16, False)
                        s.sendall(self.w.take())
                        self.replies.append(t_us)
                elif fr.msgid == M.HIL_STATE_QUATERNION.msgid:
                    self.hsq_times.append(M.HIL_STATE_QUATERNION.struct.unpack(fr.payload)[0])
                elif fr.msgid == M.HEARTBEAT.msgid and M.decode_heartbeat(fr.payload)[3] == M.MAV_STATE_POWEROFF:
                    self.ended = True


def _sitl_summary(text: str) -> dict:
    line = next(ln for ln in text.splitlines() if ln.startswith("sitl: ") and " link {" in ln)
    return json.loads(line.split(" link ", 1)[1])


def _fly_px4(every: int, duration: float, extra=()):
    inst = free_instance()
    sim = None
    try:
        sim = _spawn(["-m", "sitl.hil", "--instance", str(inst), "--speedup", "0", "--duration", repr(duration),
                      "--accept-timeout", str(START_S), *extra])
        px4 = Px4StandIn(4560 + inst, every)
        s = px4.connect(sim)
        t0 = time.monotonic()
        try:
            px4.fly(s)
        finally:
            s.close()
        wall = time.monotonic() - t0
        _out, err = sim.communicate(timeout=TIMEOUT_S)
        return px4, sim.returncode, err, wall
    finally:
        _kill(sim)
        release_instance(inst)


@pytest.fixture(scope="module")
def px4_flights():
    """Both PX4 stand-in flights at once (two sitl processes; their start-ups overlap)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(2) as pool:
        every2 = pool.submit(_fly_px4, 2, 10.0)
        every3 = pool.submit(_fly_px4, 3, 2.0, ("--step-wait", "0.002"))
        return {2: every2.result(), 3: every3.result()}


def test_px4_standin_flies_10_s_through_the_sitl(px4_flights):
    """Answers on every 2nd sensor message, stamped with the latest time: the sitl flies all 10 s (5000 ticks),
    takes each answer as answering both pending ticks, and sends no ODOMETRY; HIL_STATE_QUATERNION comes at
    the 5 ms PX4 asked for."""
    px4, rc, err, wall = px4_flights[2]
    assert rc == 0, err
    assert "Traceback" not in err
    assert "end of the run at t = 10.000 s" in err, err
    st = _sitl_summary(err)
    n = len(px4.sensor_times)
    assert n == 5001 and px4.sensor_times[-1] == 10_000_000          # ticks 0..5000, every 2 ms
    assert px4.received.get("ODOMETRY", 0) == 0 and st["odometry_sent"] == 0
    assert st["peer_autopilot"] == M.MAV_AUTOPILOT_PX4
    assert st["commands"] + st["covered_ticks"] + st["held_ticks"] == 5001
    assert st["covered_ticks"] >= 2000                                # one answer covered two ticks
    assert st["stale_commands"] == 0 and st["future_commands"] == 0
    assert len(px4.replies) >= 2400 and st["commands"] + st["late_commands"] <= len(px4.replies)
    hsq = px4.hsq_times
    assert len(hsq) >= 1900 and st["hil_state_quaternion_sent"] == len(hsq)   # 200 Hz asked: ~2000 in 10 s
    gaps = {b - a for a, b in zip(hsq[:-1], hsq[1:], strict=True)}
    assert gaps <= {4000, 6000}                                       # 5 ms on the 2 ms tick grid
    print(f"\nPX4 stand-in, 10 s: {n} HIL_SENSOR, {len(px4.replies)} replies ({n / len(px4.replies):.2f} sensor "
          f"messages per reply), sitl: {st['commands']} answers, {st['covered_ticks']} covered, "
          f"{st['held_ticks']} held, ODOMETRY sent {st['odometry_sent']}, HSQ {len(hsq)}; {wall:.1f} s wall")


def test_px4_standin_answering_every_third_sensor_message(px4_flights):
    """An actuator update every 3rd sensor message: the sitl's pipelined tick k waits for an answer that only
    comes with tick k+2, so after the (short) step wait it holds the last command, as Gazebo does; the run
    completes and the later answers cover the held ticks."""
    px4, rc, err, _wall = px4_flights[3]
    assert rc == 0, err
    assert "Traceback" not in err
    st = _sitl_summary(err)
    assert len(px4.sensor_times) == 1001
    assert st["held_ticks"] > 0 and st["covered_ticks"] > 0
    assert st["commands"] + st["covered_ticks"] + st["held_ticks"] == 1001
    assert st["odometry_sent"] == 0 and px4.received.get("ODOMETRY", 0) == 0


# ---------------------------------------------------------------- Gazebo stand-in (drives our autopilot)
STEP_US = 4000            # 250 Hz
MARS_G = 3.7207           # the stand-in's IMU at rest: specific force -g (FRD, z down)


def _gazebo(port: int, steps: int, srv: socket.socket):
    """Gazebo's plugin: accept one autopilot; per step wait for the answer to the previous HIL_SENSOR, send
    HIL_SENSOR + HIL_STATE_QUATERNION (+ a forward-looking DISTANCE_SENSOR every 5th step); sysid 1 / compid
    200, no heartbeat.  Returns (answers' stamps, connection) or the connection closed early."""
    from autopilot.inputs import RangeSample, TruthSample

    conn, _ = srv.accept()
    conn.settimeout(TIMEOUT_S)
    w, p = M.Writer(1, 200), M.Parser()
    answers: list[int] = []
    for k in range(steps):
        t = k * STEP_US
        if k:
            while len(answers) < k:                   # the answer to the previous HIL_SENSOR
                data = conn.recv(65536)
                if not data:
                    return answers, None
                answers += [M.decode_actuator_controls(f.payload)[0] for f in p.feed(data)
                            if f.msgid == M.HIL_ACTUATOR_CONTROLS.msgid]
        if k % 5 == 0:
            v = list(M._distance_values(RangeSample(t, 3.0, 0.1, 40.0)))
            v[6] = 0                                  # MAV_SENSOR_ROTATION_NONE: forward, not height
            w.add(M.DISTANCE_SENSOR, *v)
        w.add(M.HIL_SENSOR, t, 0.0, 0.0, -MARS_G, 0.0, 0.0, 0.0, 0.2, 0.0, 0.4, 6.1, 0.0, 0.0, -60.0,
              0x1FFF, 0)
        M.add_hil_state_quaternion(w, TruthSample(t, (0.0, 0.0, -0.3), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0),
                                                  (0.0, 0.0, 0.0)), 18.4, 77.4, -2569.0, 3396190.0)
        try:
            conn.sendall(w.take())
        except OSError:
            return answers, None
    return answers, conn


def _listen(port: int) -> socket.socket:
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    srv.settimeout(START_S)
    return srv


def test_gazebo_standin_drives_our_autopilot():
    """Truth feedback without ODOMETRY: one line naming ODOMETRY, exit 1, no traceback.  On the filter: it
    answers every HIL_SENSOR with that sensor's time, ignores the forward rangefinder (counted) and ends
    normally when the stand-in announces the end."""
    from concurrent.futures import ThreadPoolExecutor

    insts = [free_instance(), free_instance()]
    srvs = [_listen(4560 + i) for i in insts]
    procs = []
    try:
        for inst, fb in zip(insts, ("truth", "ekf"), strict=True):
            procs.append(_spawn(["-m", "autopilot", "--instance", str(inst), "--feedback", fb,
                                 "--connect-timeout", str(START_S)]))
        with ThreadPoolExecutor(2) as pool:
            f_truth = pool.submit(_gazebo, 4560 + insts[0], 50, srvs[0])
            f_ekf = pool.submit(_gazebo, 4560 + insts[1], 500, srvs[1])       # 2 s of simulated time
            answers_t, conn_t = f_truth.result(timeout=START_S + TIMEOUT_S)
            answers_e, conn_e = f_ekf.result(timeout=START_S + TIMEOUT_S)
        # truth: stopped at the first tick, one line
        _o, err_t = procs[0].communicate(timeout=TIMEOUT_S)
        assert procs[0].returncode == 1, err_t
        assert "Traceback" not in err_t
        errors = [ln for ln in err_t.splitlines() if ln.startswith("error:")]
        assert len(errors) == 1 and "ODOMETRY" in errors[0] and "--feedback truth" in errors[0], err_t
        assert answers_t == [] and conn_t is None        # it never flew a tick on a state it does not have
        # ekf: every step answered with its own time, then a normal end
        assert conn_e is not None, procs[1].stderr.read()
        assert answers_e == [STEP_US * k for k in range(499)]
        w = M.Writer(1, 200)
        M.add_heartbeat(w, M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_INVALID, 0, M.MAV_STATE_POWEROFF)
        conn_e.sendall(w.take())
        _o, err_e = procs[1].communicate(timeout=TIMEOUT_S)
        conn_e.close()
        assert procs[1].returncode == 0, err_e
        assert "Traceback" not in err_e and "error:" not in err_e
        link = json.loads(err_e.strip().splitlines()[-1].split(" link ", 1)[1])
        assert link["range_not_downward"] == 100 and link["truth_ticks"] == 0
        assert link["ticks"] == 500
    finally:
        _kill(*procs)
        for s in srvs:
            s.close()
        for i in insts:
            release_instance(i)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q", "-s"]))
