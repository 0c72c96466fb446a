"""Differential fuzzing: the Python parser and the C parser (shared library) must agree, and the
C core acts on exactly the frames the Python parser finds.

Default: 2000 examples for the parser comparison, 1000 for the core, 500 for the encoders (about
6 s in all). RINGROTOR_FUZZ_EXAMPLES=100000 runs every test with that many: the long campaign
(figures in docs/safety_serial.md).
"""
import os

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.servo import protocol as p
from sim.servo_board import core_lib

def examples(default: int) -> int:
    return int(os.environ.get("RINGROTOR_FUZZ_EXAMPLES", default))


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

# frames for the whole core: no SET_CONFIG (its effect is not modelled here), many valid targets
targets = st.builds(lambda seq, um: p.encode_message(p.SetTarget(um), seq), st.integers(0, 255),
                    st.integers(p.SIZE_HARD_MIN_UM - 1000, p.SIZE_HARD_MAX_UM + 1000))
core_frames = st.builds(lambda t, s, pl, v: p.encode_frame(t, s, pl, version=v),
                        st.sampled_from([t for t in range(256) if t != p.MsgType.SET_CONFIG]), st.integers(0, 255),
                        st.binary(max_size=p.MAX_PAYLOAD), st.sampled_from([p.PROTOCOL_VERSION, 2]))
core_chunks = st.lists(st.one_of(targets, core_frames, mutated(), st.binary(max_size=80)), max_size=6)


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


@settings(max_examples=examples(2000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(chunks)
def test_that_python_and_c_parsers_agree_on_any_byte_stream(firmware_build, parts):
    data = b"".join(parts)
    assert python_events(data) == c_events(data)


@settings(max_examples=examples(500), deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.binary(max_size=p.MAX_PAYLOAD))
def test_that_python_and_c_encoders_produce_identical_frames(firmware_build, type_, seq, payload):
    wire = p.encode_frame(type_, seq, payload)
    assert core_lib.encode_frame_c(type_, seq, payload) == wire
    assert python_events(wire) == [("frame", type_, seq, payload)]


@settings(max_examples=examples(1000), deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(core_chunks)
def test_that_the_core_counts_and_applies_exactly_the_frames_the_python_parser_finds(firmware_build, parts):
    data = b"\x00".join(parts) + b"\x00"
    board = core_lib.CoreBoard()
    try:
        board.step(921)  # boots holding the L size
        board.rx(data)
        st_ = p.State.unpack(board.state_payload())
        tx = board.take_tx()
    finally:
        board.close()
    events = p.StreamParser().feed(data)
    good = [e for e in events if isinstance(e, p.Frame)]
    assert st_.rx_frames == len(good)
    assert st_.rx_crc_errors == sum(e is p.ParseError.CRC for e in events)
    assert st_.rx_framing_errors == sum(e in (p.ParseError.COBS, p.ParseError.SHORT, p.ParseError.OVERFLOW)
                                        for e in events)
    applied = [int.from_bytes(f.payload, "little") for f in good if f.type == p.MsgType.SET_TARGET
               and len(f.payload) == 4 and p.SIZE_HARD_MIN_UM <= int.from_bytes(f.payload, "little") <= p.SIZE_HARD_MAX_UM]
    assert st_.target_um == (applied[-1] if applied else p.SIZE_HARD_MAX_UM)
    replies = p.StreamParser().feed(tx)
    assert all(isinstance(r, p.Frame) and r.version == p.PROTOCOL_VERSION for r in replies)
    assert len(replies) == len(good) + sum(isinstance(e, tuple) for e in events)  # one reply per request
