"""Differential fuzzing: the Python parser and the C parser (shared library) must agree.

Default: a modest number of examples. RINGROTOR_FUZZ_EXAMPLES=100000 runs the long campaign.
"""
import os

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.servo import protocol as p
from sim.servo_board import core_lib

EXAMPLES = int(os.environ.get("RINGROTOR_FUZZ_EXAMPLES", "300"))
C_ERRORS = {-1: "overflow", -2: "cobs", -3: "short", -4: "crc"}

frames = st.builds(lambda t, s, pl, v: p.encode_frame(t, s, pl, version=v),
                   st.integers(0, 255), st.integers(0, 255), st.binary(max_size=p.MAX_PAYLOAD),
                   st.sampled_from([p.PROTOCOL_VERSION, p.PROTOCOL_VERSION, 0, 2]))


@st.composite
def mutated(draw):
    wire = bytearray(draw(frames))
    op = draw(st.sampled_from(["flip", "truncate", "insert", "delete"]))
    i = draw(st.integers(0, len(wire) - 1))
    if op == "flip":
        wire[i] ^= 1 << draw(st.integers(0, 7))
    elif op == "truncate":
        del wire[i:]
    elif op == "insert":
        wire.insert(i, draw(st.integers(0, 255)))
    else:
        del wire[i]
    return bytes(wire)


chunks = st.lists(st.one_of(frames, mutated(), st.binary(max_size=80), st.just(b"\x00")), max_size=8)


def python_events(data: bytes) -> list:
    out = []
    for ev in p.StreamParser().feed(data):
        if isinstance(ev, p.Frame):
            out.append(("frame", ev.type, ev.seq, ev.payload))
        elif isinstance(ev, tuple):
            out.append(("version", ev[1].type, ev[1].seq, ev[1].payload))
        else:
            out.append(ev.value)
    return out


def c_events(data: bytes) -> list:
    parser = core_lib.CoreParser()
    out = []
    try:
        for b in data:
            r, f = parser.feed_byte(b)
            if r == 1:
                out.append(("frame", f[1], f[2], f[3]))
            elif r == -5:
                out.append(("version", f[1], f[2], f[3]))
            elif r:
                out.append(C_ERRORS[r])
    finally:
        parser.close()
    return out


@settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks)
def test_that_python_and_c_parsers_agree_on_any_byte_stream(firmware_build, parts):
    data = b"".join(parts)
    assert python_events(data) == c_events(data)


@settings(max_examples=EXAMPLES, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=p.MAX_PAYLOAD))
def test_that_python_and_c_encoders_produce_identical_frames(firmware_build, type_, seq, payload):
    wire = p.encode_frame(type_, seq, payload)
    assert core_lib.encode_frame_c(type_, seq, payload) == wire
    assert python_events(wire) == [("frame", type_, seq, payload)]
