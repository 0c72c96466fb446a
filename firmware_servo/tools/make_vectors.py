"""Regenerate test_vectors.json from the Python codec (a maintainer tool, run by hand).

The CRC and COBS known answers are published values, independent of either implementation;
the frame vectors pin the wire bytes so that the C and Python codecs cannot drift apart.
Usage: python firmware_servo/tools/make_vectors.py > firmware_servo/test_vectors.json
"""
from __future__ import annotations

import dataclasses
import json
import sys

from onboard.servo import protocol as p

COBS_KNOWN = [  # Wikipedia "Consistent Overhead Byte Stuffing" examples
    ("00", "0101"), ("0000", "010101"), ("001100", "01021101"), ("11220033", "0311220233"),
    ("11223344", "0511223344"), ("11000000", "0211010101"),
    (bytes(range(1, 255)).hex(), "ff" + bytes(range(1, 255)).hex()),
    (bytes(range(0, 255)).hex(), "01ff" + bytes(range(1, 255)).hex()),
    (bytes(range(1, 256)).hex(), "ff" + bytes(range(1, 255)).hex() + "02ff"),
]
CRC_KNOWN = [("313233343536373839", 0x29B1), ("", 0xFFFF)]  # CRC-16/CCITT-FALSE check value

MESSAGES = [
    ("ping", p.Ping(0xDEADBEEF), 1),
    ("pong", p.Pong(0xDEADBEEF), 1),
    ("set_target_0.300m", p.SetTarget(300_000), 2),
    ("set_target_out_of_range_0.500m", p.SetTarget(500_000), 3),
    ("set_target_zero_payload", p.SetTarget(0), 0),
    ("get_config", p.GetConfig(), 4),
    ("set_config_defaults", p.SetConfig(), 5),
    ("config_custom", p.BoardConfig(sigma_ms=200, size_min_um=290_000, size_max_um=400_000,
                                    rate_max_um_s=50_000, adc_at_min=900, adc_at_max=100,
                                    pulse_neutral_us=1520, pulse_span_us=400, watchdog_ms=300), 6),
    ("get_version", p.GetVersion(), 7),
    ("version", p.Version(1, "0.1.0"), 7),
    ("ack_set_target", p.Ack(p.MsgType.SET_TARGET), 2),
    ("error_out_of_range", p.ErrorReply(p.ErrorCode.OUT_OF_RANGE, p.MsgType.SET_TARGET), 3),
    ("state", p.State(size_um=351_234, target_um=300_000, servo_cmd_permille=-1000, pulse_us=2000,
                      adc_raw=512, flags=0x06, rx_frames=1234, rx_crc_errors=2, rx_framing_errors=3,
                      rx_rejected=1, watchdog_trips=0, loop_overruns=0, tx_dropped=0,
                      uptime_ms=123_456), 200),
]


def fields(msg) -> dict:
    return {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}


def parser_check(streams, frames) -> None:
    """The hand-written expectations must match what the Python parser does."""
    for name, wire, expected in streams:
        got = []
        for ev in p.StreamParser().feed(wire):
            if isinstance(ev, p.Frame):
                got.append(next(i for i, f in enumerate(frames)
                                if (f["type"], f["seq"]) == (ev.type, ev.seq)))
            elif isinstance(ev, tuple):
                got.append(f"{ev[0].value}:{ev[1].type}:{ev[1].seq}")
            else:
                got.append(ev.value)
        if got != expected:
            raise SystemExit(f"stream {name}: parser gives {got}, expected {expected}")


def main() -> None:
    frames = [
        {"name": name, "type": int(msg.TYPE), "seq": seq, "payload_hex": msg.pack().hex(),
         "message": type(msg).__name__, "fields": fields(msg),
         "wire_hex": p.encode_message(msg, seq).hex()}
        for name, msg, seq in MESSAGES
    ]
    ping = bytes.fromhex(frames[0]["wire_hex"])
    target = bytes.fromhex(frames[2]["wire_hex"])
    corrupted = bytearray(target)
    corrupted[4] ^= 0x01
    streams = [
        ("empty_delimiters", b"\x00\x00\x00", []),
        ("garbage_then_frame", b"\x13\x37\xff\x42\x00" + ping, ["cobs", 0]),
        ("corrupted_byte", bytes(corrupted), ["crc"]),
        ("truncated_mid_block", target[:6] + b"\x00" + ping, ["cobs", 0]),
        ("truncated_at_block_end", target[:7] + b"\x00" + ping, ["crc", 0]),
        ("too_short", p.cobs_encode(b"\x01\x02\x03") + b"\x00", ["short"]),
        ("bad_cobs", b"\x05\x11\x00", ["cobs"]),
        ("overflow_then_frame", b"\x07" * 70 + b"\x00" + ping, ["overflow", 0]),
        ("wrong_version", p.encode_frame(p.MsgType.PING, 9, b"\x01\x02\x03\x04", version=2),
         ["version:1:9"]),
        ("two_frames_back_to_back", ping + target, [0, 2]),
    ]
    parser_check(streams, frames)
    doc = {
        "protocol_version": p.PROTOCOL_VERSION,
        "crc16": [{"data_hex": d, "crc": c} for d, c in CRC_KNOWN],
        "cobs": [{"decoded_hex": d, "encoded_hex": e} for d, e in COBS_KNOWN],
        "frames": frames,
        "streams": [{"name": n, "wire_hex": w.hex(), "events": ev} for n, w, ev in streams],
    }
    json.dump(doc, sys.stdout, indent=1)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
