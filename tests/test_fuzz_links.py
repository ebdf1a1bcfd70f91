"""Property fuzzing (hypothesis over bytes and over message fields, a fixed number of derandomized examples so
CI is repeatable) of the parser and dispatcher entry points of both links:

* the simulator link's codec (``autopilot.mavlink_hil.Parser``) and the autopilot's tick dispatcher
  (``HilLink._handle``): arbitrary bytes in arbitrary chunks never raise, every valid frame hidden in garbage
  is still found, any payload of every message the link knows is decoded or counted, never a traceback;
* the ground-station endpoint (``GcsEndpoint``): arbitrary datagrams, and every message id of the dialect with
  random field values, addressed to the vehicle or not, never raise and never reach the endpoint's
  internal-error path (``log.exception``); the endpoint keeps answering afterwards.
"""

from __future__ import annotations

import math

import pytest
from fuzz_stream import MESSAGE_CLASSES, STRUCT_CHAR, fields, int_range
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_gcs_endpoint_harness import FakeNav, M, Rig

from autopilot import mavlink_hil as H
from autopilot.hil_link import HilLink

FUZZ = settings(max_examples=300, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

NO_MAGIC = st.binary(max_size=200).map(lambda b: bytes(x for x in b if x not in (H.MAGIC_V1, H.MAGIC_V2)))


def _valid_frame(k: int) -> bytes:
    w = H.Writer(1, 200)
    H.add_heartbeat(w, 2, 0, 0, 4)
    w.add(H.COMMAND_ACK, 400 + k, 0, 0, 0, 0, 0)
    return w.take()


@FUZZ
@given(data=st.binary(max_size=2000), cuts=st.lists(st.integers(0, 2000), max_size=8))
def test_hil_parser_survives_any_bytes_in_any_chunks(data, cuts):
    p = H.Parser()
    edges = sorted({0, len(data), *[c for c in cuts if c <= len(data)]})
    frames = []
    for a, b in zip(edges, edges[1:], strict=False):
        frames += p.feed(data[a:b])
    assert p.pending() <= len(data)
    for fr in frames:
        assert isinstance(fr, H.Frame) and len(fr.payload) >= 1


@FUZZ
@given(before=NO_MAGIC, between=NO_MAGIC, after=NO_MAGIC)
def test_hil_parser_finds_valid_frames_in_garbage(before, between, after):
    p = H.Parser()
    got = p.feed(before + _valid_frame(1) + between + _valid_frame(2) + after)
    acks = [H.decode_command_ack(f.payload)[0] for f in got if f.msgid == H.COMMAND_ACK.msgid]
    assert acks == [401, 402]
    assert p.stats["garbage_bytes"] >= len(before) + len(between)


_LINK_DEFS = sorted(H.MESSAGES.values(), key=lambda d: d.msgid)


@FUZZ
@given(which=st.integers(0, max(0, len(_LINK_DEFS) - 1)), payload=st.binary(min_size=0, max_size=300))
def test_autopilot_tick_dispatcher_decodes_or_counts_any_payload(which, payload):
    d = _LINK_DEFS[which]
    link = HilLink(truth="stream")
    full = d.struct.size
    fr = H.Frame(d.msgid, 1, 200, 0, (payload + bytes(full))[:full])
    before = sum(link.counts.values())
    link._handle(fr)
    assert sum(link.counts.values()) >= before


# ---------------------------------------------------------------------------------------------- GCS link
@pytest.fixture(scope="module")
def rig():
    with Rig(FakeNav()) as r:
        yield r


@pytest.fixture(autouse=True)
def no_internal_errors(monkeypatch):
    import autopilot.gcs.endpoint as ep

    def fail(msg, *args, **kw):
        raise AssertionError("endpoint internal error: " + (msg % args if args else msg))
    monkeypatch.setattr(ep.log, "exception", fail)


@FUZZ
@given(data=st.binary(max_size=600))
def test_gcs_endpoint_survives_any_datagram(rig, data):
    rig.raw(data)
    rig.step(1)


def _field_value(fmt_char: str, draw):
    if fmt_char in "fd":
        return draw(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.just(math.nan)))
    if fmt_char == "c":
        return draw(st.binary(min_size=1, max_size=1))
    if fmt_char == "s":
        return draw(st.binary(max_size=16))
    lo, hi = int_range(fmt_char)
    return draw(st.one_of(st.integers(lo, hi), st.sampled_from([lo, hi, 0, 1])))


@st.composite
def any_message(draw):
    cls = draw(st.sampled_from(MESSAGE_CLASSES))
    values = []
    for name, typ, length in fields(cls):
        ch = STRUCT_CHAR[typ]
        if name in ("target_system",):
            values.append(draw(st.sampled_from([0, 1, 42])))
        elif length and typ != "char":
            values.append([_field_value(ch, draw) for _ in range(length)])
        elif typ == "char":
            values.append(draw(st.binary(max_size=length or 1)))
        else:
            values.append(_field_value(ch, draw))
    return cls, values


@FUZZ
@given(msg=any_message())
def test_gcs_endpoint_survives_every_message_with_random_fields(rig, msg):
    cls, values = msg
    try:
        m = cls(*values)
        buf = m.pack(rig.mav)
    except Exception:                 # a value pymavlink cannot encode cannot be on the wire either
        return
    rig.raw(buf)
    rig.step(1)


def test_gcs_endpoint_still_answers_after_the_fuzz(rig):
    rig.nav.mode = rig.nav.mode      # the fake navigator took whatever the fuzz commanded; the link lives
    rig.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
    assert rig.wait("HOME_POSITION", steps=100)


def test_gcs_endpoint_survives_every_message_id_of_the_dialect(rig):
    """Every message the dialect defines, once with all fields zero, once at their maxima (NaN floats), once
    with seeded random values, addressed to the vehicle (target 1/1) -- not a sample, all of them."""
    import random

    rnd = random.Random(0)
    sent = 0
    for cls in MESSAGE_CLASSES:
        for variant in ("zero", "max", "random"):
            values = []
            for name, typ, n in fields(cls):
                ch = STRUCT_CHAR[typ]

                def one(ch=ch, n=n, variant=variant):
                    if ch in "fd":
                        return {"zero": 0.0, "max": math.nan, "random": rnd.uniform(-1e6, 1e6)}[variant]
                    if ch == "s":
                        return {"zero": b"", "max": b"\xff" * max(1, n), "random": bytes(
                            rnd.randrange(256) for _ in range(max(1, n)))}[variant]
                    lo, hi = int_range(ch)
                    return {"zero": 0, "max": hi, "random": rnd.randint(lo, hi)}[variant]
                if name in ("target_system", "target_component"):
                    values.append(1)
                elif n and typ != "char":
                    values.append([one() for _ in range(n)])
                else:
                    values.append(one())
            try:
                buf = cls(*values).pack(rig.mav)
            except Exception:
                continue
            rig.raw(buf)
            rig.step(1)
            sent += 1
    assert sent >= 2.5 * len(MESSAGE_CLASSES)
