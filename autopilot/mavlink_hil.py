"""The HIL link's MAVLink codec: the one module that owns pymavlink for the simulator link.

Both processes speak PX4's simulator API (``../shared/reference/px4-simulator-api.md``) through this module:
the autopilot process (``autopilot.hil_link``) and the sitl process (``sitl.hil``, which imports this public
link interface as it imports ``autopilot.inputs``; the GCS endpoint has its own adapter).

Why a codec of our own: the link carries ~5 messages per 2 ms control period each way of a lockstep run, and
pymavlink's generic pack/parse costs ~36 us per HIL_SENSOR/HIL_ACTUATOR_CONTROLS round trip (object per
message, per-field attribute access, a byte-at-a-time parser state machine), about a fifth of the whole
period budget at 10x real time.  This codec packs every message of a tick into one buffer with precompiled
``struct.Struct`` objects and parses a whole received buffer at once (~2-4 us per message).  Message ids,
CRC extras, wire field order and struct formats are read from pymavlink's generated MAVLink 2 dialect
(never retyped), and a test checks the bytes against pymavlink's encoder and decoder byte for byte.  The CRC is
CRC-16/MCRF4XX over header (without the magic) + payload + crc_extra, computed by ``fastcrc`` (pymavlink's
own accelerated CRC dependency).

Framing: MAVLink 2 (magic 0xFD), unsigned, trailing zero bytes of the payload truncated (at least one byte kept),
as pymavlink and the C library send; MAVLink 1 frames (0xFE) are parsed too.  Whatever does not parse (bad CRC,
unknown message id, a length field that is not the message's, bytes between frames) is counted in
``Parser.stats`` and dropped: the parser resynchronises on the next magic byte and never raises.

Message set and meaning (the channel map of the controls is ``autopilot.actuators``):

sitl -> autopilot, per control tick k (t_k = time_usec, simulation time in us since the run started):
  - DISTANCE_SENSOR (132) when a rangefinder sample arrives: cm, orientation 25 (downward), type laser, id 0;
    ``current_distance`` = UINT16_MAX when there is no return (NaN in ``RangeSample``); time_boot_ms = t // 1000.
  - HIL_OPTICAL_FLOW (114) per camera sample arriving at this tick: time_usec = the *capture* stamp, flow and
    derotation gyro integrals (rad), quality, distance (m, -1 unknown).
  - DEBUG_VECT (250) named ``INCL`` when an inclinometer sample arrives: there is no standard inclinometer
    message; x = roll (rad), y = pitch (rad), z = 1.0 if valid (on the ground) else 0.0, time_usec = sample time.
  - ODOMETRY (331), only to a peer that asked (SET_MESSAGE_INTERVAL / REQUEST_MESSAGE, below): ground truth,
    float32-exact (for ``--feedback truth``, the filter's initial condition and the flight record):
    frame_id = child_frame_id = MAV_FRAME_LOCAL_NED (1): position and *velocity* NED (m, m/s), q (w, x, y, z)
    body FRD -> NED, body rates FRD (rad/s), pose_covariance[0] = NaN (unknown), estimator_type 0.  Never to
    PX4 (it would publish it as external-vision odometry).
  - HIL_STATE_QUATERNION (115), only when asked (PX4 asks at 5 ms): the same truth for standard consumers
    (quantised: degE7, mm, cm/s, mG).
  - COMMAND_ACK (77) for each request.
  - HIL_SENSOR (107), last: the IMU (accel m/s^2 specific force, gyro rad/s, FRD), id 0, fields_updated =
    ACCEL | GYRO (0x3F; Mars: no magnetometer, no barometer).  Its time_usec is the autopilot's only clock; its
    arrival completes tick k (the samples of the tick are the IMU first, then the others in the order sent).
    fields_updated 0: the clock only (an IMU sample dropped by an injected fault, ``sitl.faults``): the tick
    carries the other samples.
autopilot -> sitl, per tick: HIL_ACTUATOR_CONTROLS (93) answering tick k (time_usec = t_k, flags bit 0
  LOCKSTEP, mode = 1 | 128 when armed), then POSITION_TARGET_LOCAL_NED (85, time_boot_ms = t_k // 1000) with
  the setpoint the core flew (NED m, m/s, m/s^2, yaw rad; type_mask 0xFFFF when idle: nothing to fly).  Every
  10th tick also LOCAL_POSITION_NED + ATTITUDE_QUATERNION with the core's state estimate (for the record).
  On connecting, before its first HEARTBEAT: COMMAND_LONG (76) SET_MESSAGE_INTERVAL (511, param1 = 331,
  param2 = one control period in us) on truth feedback, REQUEST_MESSAGE (512, param1 = 331: once, the launch
  pad) on the filter.  PX4's simulator module sends SET_MESSAGE_INTERVAL (param1 = 115, param2 = 5000) and
  one HEARTBEAT with autopilot MAV_AUTOPILOT_PX4 (12), and answers with the latest HIL_SENSOR time it has seen.
  A ground station's MAV_CMD_INJECT_FAILURE (SIM_FAULT_EN 1) goes on as COMMAND_LONG 420 (param1-3 as sent,
  param4 the control tick it applies from: the step's + 2), before that tick's answer; COMMAND_ACK back.
Either side: HEARTBEAT (the autopilot's first one starts the sensor data).  ``system_status``
MAV_STATE_POWEROFF (8) announces a deliberate end of the run (the peer then closes): a close without it is a
lost link.
"""

from __future__ import annotations

import math
import os
import socket
import struct
from typing import NamedTuple

os.environ.setdefault("MAVLINK20", "1")

import fastcrc  # noqa: E402  (pymavlink's accelerated CRC dependency)
from pymavlink.dialects.v20 import common as _mav  # noqa: E402

from .inputs import FlowSample, ImuSample, RangeSample, TiltSample, TruthSample  # noqa: E402

_crc16 = fastcrc.crc16.mcrf4xx

HIL_SENSOR_ACCEL = 0x7
HIL_SENSOR_GYRO = 0x38
HIL_SENSOR_IMU = HIL_SENSOR_ACCEL | HIL_SENSOR_GYRO
LOCKSTEP_FLAG = 1                      # HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
MODE_CUSTOM = 1                        # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
MODE_ARMED = 128                       # MAV_MODE_FLAG_SAFETY_ARMED
ROT_PITCH_270 = 25                     # MAV_SENSOR_ROTATION_PITCH_270: downward
MAV_FRAME_LOCAL_NED = 1
MAV_STATE_ACTIVE = 4
MAV_STATE_POWEROFF = 8
UINT16_MAX = 0xFFFF
INCL_NAME = b"INCL"
TYPE_MASK_IDLE = 0xFFFF

MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
_HDR2 = struct.Struct("<7B")        # magic, len, incompat, compat, seq, sysid, compid (the msgid follows)
_CRC = struct.Struct("<H")


class MsgDef:
    """One message: id, crc_extra, payload length and a struct in wire order (from pymavlink's dialect)."""

    __slots__ = ("name", "msgid", "crc_extra", "struct", "length", "fields", "id_bytes", "extra_byte")

    def __init__(self, cls):
        self.name = cls.msgname
        self.msgid = cls.id
        self.crc_extra = cls.crc_extra
        self.struct = struct.Struct(cls.unpacker.format)
        self.length = self.struct.size
        self.fields = list(cls.ordered_fieldnames)
        self.id_bytes = self.msgid.to_bytes(3, "little")     # the MAVLink 2 header's msgid field
        self.extra_byte = bytes((self.crc_extra,))           # the CRC's last input byte


def _def(name: str) -> MsgDef:
    return MsgDef(getattr(_mav, "MAVLink_" + name.lower() + "_message"))


HEARTBEAT = _def("HEARTBEAT")
HIL_SENSOR = _def("HIL_SENSOR")
HIL_ACTUATOR_CONTROLS = _def("HIL_ACTUATOR_CONTROLS")
DISTANCE_SENSOR = _def("DISTANCE_SENSOR")
HIL_OPTICAL_FLOW = _def("HIL_OPTICAL_FLOW")
DEBUG_VECT = _def("DEBUG_VECT")
ODOMETRY = _def("ODOMETRY")
HIL_STATE_QUATERNION = _def("HIL_STATE_QUATERNION")
POSITION_TARGET_LOCAL_NED = _def("POSITION_TARGET_LOCAL_NED")
LOCAL_POSITION_NED = _def("LOCAL_POSITION_NED")
ATTITUDE_QUATERNION = _def("ATTITUDE_QUATERNION")
COMMAND_LONG = _def("COMMAND_LONG")
COMMAND_ACK = _def("COMMAND_ACK")
MESSAGES = {d.msgid: d for d in (HEARTBEAT, HIL_SENSOR, HIL_ACTUATOR_CONTROLS, DISTANCE_SENSOR, HIL_OPTICAL_FLOW,
                                 DEBUG_VECT, ODOMETRY, HIL_STATE_QUATERNION, POSITION_TARGET_LOCAL_NED,
                                 LOCAL_POSITION_NED, ATTITUDE_QUATERNION, COMMAND_LONG, COMMAND_ACK)}
_CRC_EXTRA = {i: d.crc_extra for i, d in MESSAGES.items()}
_LENGTH = {i: d.length for i, d in MESSAGES.items()}
_V1_IDS = {i for i in MESSAGES if i < 256}
_KNOWN = {i: (d.extra_byte, d.length) for i, d in MESSAGES.items()}   # the parser's per-frame lookup

MAV_TYPE_COAXIAL = _mav.MAV_TYPE_COAXIAL
MAV_AUTOPILOT_GENERIC = _mav.MAV_AUTOPILOT_GENERIC
MAV_TYPE_GENERIC = _mav.MAV_TYPE_GENERIC
MAV_AUTOPILOT_INVALID = _mav.MAV_AUTOPILOT_INVALID
MAV_AUTOPILOT_PX4 = _mav.MAV_AUTOPILOT_PX4                          # 12: what PX4's simulator module says
MAV_CMD_SET_MESSAGE_INTERVAL = _mav.MAV_CMD_SET_MESSAGE_INTERVAL    # 511
MAV_CMD_REQUEST_MESSAGE = _mav.MAV_CMD_REQUEST_MESSAGE              # 512
MAV_CMD_INJECT_FAILURE = _mav.MAV_CMD_INJECT_FAILURE                # 420: forwarded to the simulator (faults)
MAV_RESULT_ACCEPTED = _mav.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = _mav.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = _mav.MAV_RESULT_UNSUPPORTED


_TIMEVAL = struct.Struct("@ll")          # struct timeval (tv_sec, tv_usec)


def kernel_timeouts(sock, seconds: float) -> None:
    """Make the link socket blocking, with its receive and send timeouts kept by the kernel (SO_RCVTIMEO,
    SO_SNDTIMEO) instead of Python's socket timeout, which runs a poll() before every recv and send: two system
    calls less per tick on each side of the link.  A call that times out then raises BlockingIOError (EAGAIN),
    which both ends count as the peer's silence like TimeoutError.  Where the options are missing: Python's
    timeout."""
    try:
        tv = _TIMEVAL.pack(int(seconds), int(round((seconds - int(seconds)) * 1e6)))
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, tv)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, tv)
        sock.settimeout(None)
    except (OSError, AttributeError, struct.error):
        sock.settimeout(seconds)


def pymavlink_instance(sysid: int, compid: int):
    """A per-process pymavlink MAVLink object (no shared global state) for anything outside the hot path."""
    return _mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)


# ---------------------------------------------------------------- framing
class Writer:
    """Packs frames into one buffer per tick: ``add(defn, *values)`` ..., then ``take()`` the bytes."""

    __slots__ = ("sysid", "compid", "seq", "buf", "log", "stamp")

    def __init__(self, sysid: int, compid: int):
        self.sysid, self.compid = sysid, compid
        self.seq = 0
        self.buf = bytearray()
        self.log: bytearray | None = None   # if set: every frame also appended as a .tlog record ...
        self.stamp = bytes(8)               # ... behind this 8-byte big-endian timestamp (us)

    def add(self, d: MsgDef, *values) -> None:
        payload = d.struct.pack(*values)
        n = len(payload.rstrip(b"\0")) or 1     # MAVLink 2 trailing-zero truncation (at least one byte kept)
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        frame = _HDR2.pack(MAGIC_V2, n, 0, 0, seq, self.sysid, self.compid) + d.id_bytes + payload[:n]
        crc = _crc16(d.extra_byte, _crc16(frame[1:]))
        frame += _CRC.pack(crc)
        self.buf += frame
        if self.log is not None:
            self.log += self.stamp + frame

    def take(self) -> bytes:
        out = bytes(self.buf)
        self.buf.clear()
        return out


class Frame(NamedTuple):
    msgid: int
    sysid: int
    compid: int
    seq: int
    payload: bytes   # zero-padded to the message's full length


class Parser:
    """Incremental frame parser: ``feed(data) -> list[Frame]``.  Counts and drops what does not parse."""

    __slots__ = ("buf", "stats", "log", "stamp")

    def __init__(self):
        self.buf = bytearray()
        self.log: bytearray | None = None   # if set: every good frame also appended as a .tlog record
        self.stamp = bytes(8)
        self.stats = {"frames": 0, "bad_crc": 0, "unknown_msgid": 0, "bad_length": 0, "garbage_bytes": 0,
                      "signed": 0}

    def pending(self) -> int:
        return len(self.buf)

    def feed(self, data: bytes) -> list[Frame]:
        buf = self.buf
        buf += data
        out = []
        i = 0
        n = len(buf)
        st = self.stats
        log = self.log
        known = _KNOWN
        crc16 = _crc16
        while i < n:
            b = buf[i]
            if b == MAGIC_V2:
                if n - i < 12:
                    break
                plen = buf[i + 1]
                incompat = buf[i + 2]
                total = 12 + plen + (13 if incompat & 1 else 0)
                if n - i < total:
                    break
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
                hdr_end = i + 10
            elif b == MAGIC_V1:
                if n - i < 8:
                    break
                plen = buf[i + 1]
                incompat = 0
                total = 8 + plen
                if n - i < total:
                    break
                msgid = buf[i + 5]
                if msgid not in _V1_IDS:
                    st["unknown_msgid"] += 1
                    st["garbage_bytes"] += 1
                    i += 1
                    continue
                hdr_end = i + 6
            else:
                st["garbage_bytes"] += 1
                i += 1
                continue
            kn = known.get(msgid)
            if kn is None:
                # unknown to this link (or a false magic): cannot check its CRC; skip the magic byte only
                st["unknown_msgid"] += 1
                st["garbage_bytes"] += 1
                i += 1
                continue
            extra_byte, full = kn
            pend = hdr_end + plen
            if crc16(extra_byte, crc16(buf[i + 1:pend])) != buf[pend] | (buf[pend + 1] << 8):
                st["bad_crc"] += 1
                st["garbage_bytes"] += 1
                i += 1          # a false magic inside garbage, or a corrupted frame: resync after it
                continue
            if plen > full or (b == MAGIC_V1 and plen != full):
                st["bad_length"] += 1
                i += total
                continue
            if incompat & 1:
                st["signed"] += 1      # accepted unsigned-checked: this link does not use signing
            payload = bytes(buf[hdr_end:pend])
            if plen < full:
                payload += bytes(full - plen)
            if b == MAGIC_V2:
                out.append(Frame(msgid, buf[i + 5], buf[i + 6], buf[i + 4], payload))
            else:
                out.append(Frame(msgid, buf[i + 3], buf[i + 4], buf[i + 2], payload))
            if log is not None:
                log += self.stamp + buf[i:i + total]
            i += total
        if out:
            st["frames"] += len(out)
        if i:
            del buf[:i]
        return out


# ---------------------------------------------------------------- messages: sitl -> autopilot
_NAN = math.nan
_ZERO21 = (0.0,) * 20


def add_hil_sensor(w: Writer, s: ImuSample) -> None:
    g, a = s.gyro, s.accel
    w.add(HIL_SENSOR, s.t_us, a[0], a[1], a[2], g[0], g[1], g[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
          HIL_SENSOR_IMU, 0)


def add_hil_sensor_clock(w: Writer, t_us: int) -> None:
    """HIL_SENSOR with no field updated (fields_updated 0): the tick's clock without an IMU sample (a dropped
    sample, ``sitl.faults`` imu_drop); the autopilot's tick then carries the other samples only."""
    w.add(HIL_SENSOR, t_us, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0)


def decode_hil_sensor(p: bytes) -> tuple[int, int, int, ImuSample]:
    """-> (fields_updated, id, time_usec, ImuSample)."""
    v = HIL_SENSOR.struct.unpack(p)
    return v[14], v[15], v[0], ImuSample(v[0], (v[4], v[5], v[6]), (v[1], v[2], v[3]))


def _distance_values(s: RangeSample) -> tuple:
    d = s.distance_m
    cm = UINT16_MAX if not math.isfinite(d) else min(UINT16_MAX - 1, max(0, int(round(d * 100.0))))
    return (s.t_us // 1000, int(round(s.min_m * 100.0)), int(round(s.max_m * 100.0)), cm,
            0, 0, ROT_PITCH_270, 255, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


def add_distance_sensor(w: Writer, s: RangeSample) -> None:
    w.add(DISTANCE_SENSOR, *_distance_values(s))


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", v))[0]


def decode_distance_sensor(p: bytes, t_us: int) -> RangeSample:
    """-> RangeSample stamped ``t_us`` (the tick it arrived with: time_boot_ms has only ms)."""
    v = DISTANCE_SENSOR.struct.unpack(p)
    cm = v[3]
    d = _NAN if cm == UINT16_MAX else _f32(cm * 0.01)
    return RangeSample(t_us, d, _f32(v[1] * 0.01), _f32(v[2] * 0.01))


def range_exact(s: RangeSample) -> bool:
    """Does DISTANCE_SENSOR's whole-centimetre encoding carry this sample exactly?"""
    r = decode_distance_sensor(DISTANCE_SENSOR.struct.pack(*_distance_values(s)), s.t_us)   # the wire's values
    same = (r.distance_m == s.distance_m) or (math.isnan(r.distance_m) and math.isnan(s.distance_m))
    return same and r.min_m == s.min_m and r.max_m == s.max_m


def add_optical_flow(w: Writer, s: FlowSample) -> None:
    w.add(HIL_OPTICAL_FLOW, s.t_us, s.integration_us, s.flow_x, s.flow_y, s.gyro_x, s.gyro_y, s.gyro_z, 0,
          s.distance_m, 0, 0, s.quality)


def decode_optical_flow(p: bytes) -> FlowSample:
    v = HIL_OPTICAL_FLOW.struct.unpack(p)
    return FlowSample(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[11], v[8])


def add_inclinometer(w: Writer, s: TiltSample) -> None:
    w.add(DEBUG_VECT, s.t_us, s.roll, s.pitch, 1.0 if s.valid else 0.0, INCL_NAME)


def decode_debug_vect(p: bytes) -> tuple[bytes, TiltSample]:
    v = DEBUG_VECT.struct.unpack(p)
    return v[4].rstrip(b"\0"), TiltSample(v[0], v[1], v[2], v[3] > 0.5)


def add_odometry(w: Writer, s: TruthSample) -> None:
    p, v, q, r = s.position, s.velocity, s.quaternion, s.rates
    w.add(ODOMETRY, s.t_us, p[0], p[1], p[2], q[0], q[1], q[2], q[3], v[0], v[1], v[2], r[0], r[1], r[2],
          *_ODOMETRY_TAIL)


_ODOMETRY_TAIL = (_NAN, *_ZERO21, _NAN, *_ZERO21, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_NED, 0, 0, 0)


def decode_odometry(p: bytes) -> TruthSample:
    v = ODOMETRY.struct.unpack(p)
    return TruthSample(v[0], (v[1], v[2], v[3]), (v[8], v[9], v[10]), (v[4], v[5], v[6], v[7]),
                       (v[11], v[12], v[13]))


def add_hil_state_quaternion(w: Writer, s: TruthSample, home_lat_deg: float, home_lon_deg: float,
                             home_alt_m: float, radius_m: float, accel_ned=(0.0, 0.0, 0.0)) -> None:
    """Truth for standard consumers: lat/lon on the sphere of ``radius_m`` about home (equirectangular, as
    ``autopilot.geodesy``), altitude mm, velocity cm/s NED, acceleration mG (PX4 divides by 1000)."""
    p, v, q, r = s.position, s.velocity, s.quaternion, s.rates
    lat = home_lat_deg + math.degrees(p[0] / radius_m)
    lon = home_lon_deg + math.degrees(p[1] / (radius_m * math.cos(math.radians(home_lat_deg))))
    lon = (lon + 180.0) % 360.0 - 180.0

    def i16(x):
        return max(-32768, min(32767, int(round(x))))

    w.add(HIL_STATE_QUATERNION, s.t_us, q[0], q[1], q[2], q[3], r[0], r[1], r[2], int(round(lat * 1e7)),
          int(round(lon * 1e7)), int(round((home_alt_m - p[2]) * 1000.0)), i16(v[0] * 100.0), i16(v[1] * 100.0),
          i16(v[2] * 100.0), 0, 0, i16(accel_ned[0] * 1000.0 / 9.80665), i16(accel_ned[1] * 1000.0 / 9.80665),
          i16(accel_ned[2] * 1000.0 / 9.80665))


def add_heartbeat(w: Writer, mav_type: int, autopilot: int, base_mode: int, system_status: int) -> None:
    w.add(HEARTBEAT, 0, mav_type, autopilot, base_mode, system_status, 3)


def decode_heartbeat(p: bytes) -> tuple[int, int, int, int]:
    """-> (type, autopilot, base_mode, system_status)."""
    v = HEARTBEAT.struct.unpack(p)
    return v[1], v[2], v[3], v[4]


def peer_said_goodbye(sock, parser, pending) -> bool:
    """Whether the frames not yet handled (``pending``) or the bytes still readable from ``sock`` (fed to
    ``parser``) hold the peer's end-of-run HEARTBEAT (MAV_STATE_POWEROFF).  Used by both ends of the link when
    a send fails: a peer that announced the end and closed is a normal end, not a lost link."""
    frames = list(pending)
    try:
        sock.setblocking(False)
        while True:
            data = sock.recv(65536)
            if not data:
                break
            frames += parser.feed(data)
    except OSError:
        pass
    for fr in frames:
        try:
            if fr.msgid == HEARTBEAT.msgid and decode_heartbeat(fr.payload)[3] == MAV_STATE_POWEROFF:
                return True
        except Exception:  # noqa: BLE001 - a frame that does not decode is not a goodbye
            pass
    return False


def add_command_long(w: Writer, command: int, *params: float, target_system: int = 0,
                     target_component: int = 0, confirmation: int = 0) -> None:
    """COMMAND_LONG with up to seven params (the rest 0); target 0/0 (broadcast), as PX4 sends its request."""
    p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
    w.add(COMMAND_LONG, *p, command, target_system, target_component, confirmation)


def decode_command_long(p: bytes) -> tuple[int, tuple]:
    """-> (command, (param1, ..., param7))."""
    v = COMMAND_LONG.struct.unpack(p)
    return v[7], v[0:7]


def add_command_ack(w: Writer, command: int, result: int, target_system: int = 0, target_component: int = 0) -> None:
    w.add(COMMAND_ACK, command, result, 0, 0, target_system, target_component)


def decode_command_ack(p: bytes) -> tuple[int, int]:
    """-> (command, result)."""
    v = COMMAND_ACK.struct.unpack(p)
    return v[0], v[1]


def distance_orientation(p: bytes) -> int:
    """DISTANCE_SENSOR's ``orientation`` (MAV_SENSOR_ORIENTATION; 25 = ROT_PITCH_270 = downward)."""
    return DISTANCE_SENSOR.struct.unpack(p)[6]


# ---------------------------------------------------------------- messages: autopilot -> sitl
def add_actuator_controls(w: Writer, t_us: int, controls, armed: bool, lockstep: bool = True) -> None:
    w.add(HIL_ACTUATOR_CONTROLS, t_us, LOCKSTEP_FLAG if lockstep else 0, *controls,
          MODE_CUSTOM | (MODE_ARMED if armed else 0))


def decode_actuator_controls(p: bytes) -> tuple[int, int, tuple, int]:
    """-> (time_usec, flags, controls[16], mode)."""
    v = HIL_ACTUATOR_CONTROLS.struct.unpack(p)
    return v[0], v[1], v[2:18], v[18]


def add_position_target(w: Writer, t_us: int, sp) -> None:
    """The core's setpoint (``autopilot.control.base.Setpoint``, or None when idle)."""
    if sp is None:
        w.add(POSITION_TARGET_LOCAL_NED, t_us // 1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
              TYPE_MASK_IDLE, MAV_FRAME_LOCAL_NED)
        return
    p, v, a = sp.position, sp.velocity, sp.acceleration
    w.add(POSITION_TARGET_LOCAL_NED, t_us // 1000, float(p[0]), float(p[1]), float(p[2]), float(v[0]),
          float(v[1]), float(v[2]), float(a[0]), float(a[1]), float(a[2]), float(sp.yaw), 0.0, 0x0800,
          MAV_FRAME_LOCAL_NED)   # 0x0800: yaw_rate ignored


def decode_position_target(p: bytes) -> tuple[int, tuple | None]:
    """-> (time_boot_ms, (n, e, d, yaw) float32 values, or None when idle)."""
    v = POSITION_TARGET_LOCAL_NED.struct.unpack(p)
    if v[12] == TYPE_MASK_IDLE:
        return v[0], None
    return v[0], (v[1], v[2], v[3], v[10])


def add_estimate(w: Writer, t_us: int, position, velocity, quaternion, rates) -> None:
    ms = t_us // 1000
    w.add(LOCAL_POSITION_NED, ms, float(position[0]), float(position[1]), float(position[2]),
          float(velocity[0]), float(velocity[1]), float(velocity[2]))
    w.add(ATTITUDE_QUATERNION, ms, float(quaternion[0]), float(quaternion[1]), float(quaternion[2]),
          float(quaternion[3]), float(rates[0]), float(rates[1]), float(rates[2]), 0.0, 0.0, 0.0, 0.0)


def _payload_of(adder, *args) -> bytes:
    w = Writer(0, 0)
    adder(w, *args)
    fr = Parser().feed(w.take())
    return fr[0].payload


__all__ = [n for n in dir() if n.isupper() or n.startswith(("add_", "decode_"))] + [
    "Frame", "MsgDef", "Parser", "Writer", "distance_orientation", "kernel_timeouts", "pymavlink_instance",
    "range_exact"]
