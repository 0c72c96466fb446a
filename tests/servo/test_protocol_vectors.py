"""The Python codec against the shared test vectors (the C unit tests use the same file)."""
import json

import pytest

from onboard.servo import protocol as p
from sim.servo_board.core_lib import FIRMWARE_DIR as FIRMWARE

VECTORS = json.loads((FIRMWARE / "test_vectors.json").read_text())


def test_that_the_vectors_use_the_current_protocol_version():
    assert VECTORS["protocol_version"] == p.PROTOCOL_VERSION


@pytest.mark.parametrize("v", VECTORS["crc16"], ids=lambda v: v["data_hex"][:12] or "empty")
def test_that_crc16_matches_the_known_answers(v):
    assert p.crc16(bytes.fromhex(v["data_hex"])) == v["crc"]


@pytest.mark.parametrize("v", VECTORS["cobs"], ids=lambda v: v["decoded_hex"][:12])
def test_that_cobs_matches_the_known_answers(v):
    dec, enc = bytes.fromhex(v["decoded_hex"]), bytes.fromhex(v["encoded_hex"])
    assert p.cobs_encode(dec) == enc
    assert p.cobs_decode(enc) == dec


@pytest.mark.parametrize("v", VECTORS["frames"], ids=lambda v: v["name"])
def test_that_each_vector_frame_encodes_and_decodes_to_its_message(v):
    wire = bytes.fromhex(v["wire_hex"])
    assert p.encode_frame(v["type"], v["seq"], bytes.fromhex(v["payload_hex"])) == wire
    (frame,) = p.StreamParser().feed(wire)
    assert (frame.type, frame.seq, frame.payload.hex()) == (v["type"], v["seq"], v["payload_hex"])
    msg = p.decode_message(frame)
    assert type(msg).__name__ == v["message"]
    assert {k: getattr(msg, k) for k in v["fields"]} == v["fields"]
    assert p.encode_message(msg, v["seq"]) == wire


@pytest.mark.parametrize("v", VECTORS["streams"], ids=lambda v: v["name"])
def test_that_the_stream_parser_reports_the_vector_events(v):
    events = []
    for ev in p.StreamParser().feed(bytes.fromhex(v["wire_hex"])):
        if isinstance(ev, p.Frame):
            events.append(next(i for i, fr in enumerate(VECTORS["frames"])
                               if (fr["type"], fr["seq"]) == (ev.type, ev.seq)))
        elif isinstance(ev, tuple):
            events.append(f"{ev[0].value}:{ev[1].type}:{ev[1].seq}")
        else:
            events.append(ev.value)
    assert events == v["events"]


def test_that_a_bad_payload_length_is_a_protocol_error():
    with pytest.raises(p.ProtocolError):
        p.decode_message(p.Frame(p.MsgType.STATE, 0, b"\x00" * 5))
