"""Serial faults between the host and the simulated boards (real pty, real link, real firmware
under simavr): byte errors, a 2 s serial loss, malformed frames. See docs/safety_serial.md."""
from __future__ import annotations

import os
import queue
import random
import time

import pytest

from onboard.errors import ConfigError, LinkTimeout
from onboard.servo import protocol as p
from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState
from onboard.servo.port import ServoPortAdapter
from sim.servo_board.wire import (ByteImpairment, ImpairmentCounters, SerialFaultConfig, load_serial_faults,
                                  serial_faults_from_mapping)


def faults_at(byte_error_rate: float, **kw) -> SerialFaultConfig:
    """A byte error rate split 60 % corrupted, 30 % dropped, 10 % duplicated bytes."""
    return SerialFaultConfig(corrupt_byte_prob=0.6 * byte_error_rate, drop_byte_prob=0.3 * byte_error_rate,
                             duplicate_byte_prob=0.1 * byte_error_rate, **kw)


def drain(q: queue.Queue) -> list:
    out = []
    while True:
        try:
            out.append(q.get_nowait())
        except queue.Empty:
            return out


# --- the fault layer itself ------------------------------------------------------------------------

def test_that_serial_fault_settings_load_from_toml_and_errors_name_the_field(tmp_path):
    path = tmp_path / "faults.toml"
    path.write_text("[faults.serial]\ncorrupt_byte_prob = 0.01\nunplug_at_s = [5.0, 20.0]\nseed = 7\n")
    cfg = load_serial_faults(path)
    assert (cfg.corrupt_byte_prob, cfg.unplug_at_s, cfg.unplug_for_s, cfg.seed) == (0.01, [5.0, 20.0], 2.0, 7)
    for table, field in (({"drop_byte_prob": 1.5}, "drop_byte_prob"), ({"corupt_byte_prob": 0.1}, "corupt_byte_prob"),
                         ({"unplug_at_s": [1.0, 2.0], "unplug_for_s": 2.0}, "overlap"),
                         ({"corrupt_byte_prob": 0.6, "drop_byte_prob": 0.6}, "must not exceed 1")):
        with pytest.raises(ConfigError, match=field):
            serial_faults_from_mapping(table)


def test_that_the_byte_impairment_hits_its_rates_and_replays_from_its_seed():
    data = bytes(random.Random(0).randrange(256) for _ in range(200_000))
    runs = []
    for _ in range(2):
        c = ImpairmentCounters()
        out = ByteImpairment(0.03, 0.015, 0.005, random.Random("seed"), c).apply(data)
        runs.append(out)
    assert runs[0] == runs[1]
    assert len(runs[0]) == len(data) - c.dropped + c.duplicated
    for count, prob in ((c.corrupted, 0.03), (c.dropped, 0.015), (c.duplicated, 0.005)):
        assert abs(count / len(data) - prob) < 5 * (prob / len(data)) ** 0.5


# --- byte errors on the live link -----------------------------------------------------------------

@pytest.mark.parametrize("byte_error_rate", [0.01, 0.05])
def test_that_under_byte_errors_commands_get_through_and_no_corrupt_frame_is_accepted(
        make_board, make_link, byte_error_rate):
    board = make_board(faults=faults_at(byte_error_rate, seed=11))
    board.record_sent_frames()
    link = make_link(board, retry_period_s=0.02, call_timeout_s=1.5)  # generous: simavr slows down on a loaded machine
    q = link.subscribe(maxsize=100_000)
    targets_um = [400_000, 395_000, 390_000, 385_000]
    latencies = []
    for i in range(40):
        t0 = time.monotonic()
        link.set_target_size_m(targets_um[i % 4] * 1e-6)  # raises LinkTimeout if it never got through
        latencies.append(time.monotonic() - t0)
        time.sleep(0.02)
    time.sleep(0.1)
    accepted = drain(q)
    sent_states = [f for f in board.sent_frames() if f.type == p.MsgType.STATE]
    truth = {(f.seq, f.payload) for f in sent_states}
    # every STATE the link accepted is exactly one the board sent
    assert accepted and all((s.seq, s.state.pack()) in truth for s in accepted)
    # the board's target only ever took a commanded value, or a hold at a watchdog trip
    states = [p.State.unpack(f.payload) for f in sent_states]
    for a, b in zip(states, states[1:]):
        if b.target_um != a.target_um:
            assert b.target_um in targets_um or b.watchdog_trips > a.watchdog_trips
    c, w, last = link.counters(), board.serial_counters(), states[-1]
    assert c.crc_errors > 0 and c.resyncs >= c.crc_errors and c.telemetry_gaps > 0
    assert last.rx_crc_errors + last.rx_framing_errors > 0 and c.retries > 0
    injected_host = w.to_host.corrupted + w.to_host.dropped + w.to_host.duplicated
    injected_board = w.to_board.corrupted + w.to_board.dropped + w.to_board.duplicated
    print(f"\n[{board.kind} BER {byte_error_rate:.0%}] to host: {injected_host}/{w.to_host.bytes_in} bytes hit, "
          f"to board: {injected_board}/{w.to_board.bytes_in}; STATE accepted {len(accepted)}/{len(sent_states)} "
          f"(all genuine); host crc {c.crc_errors} framing {c.framing_errors} resyncs {c.resyncs} "
          f"gaps {c.telemetry_gaps}; board crc {last.rx_crc_errors} framing {last.rx_framing_errors} "
          f"watchdog trips {last.watchdog_trips}; 40/40 commands, retries {c.retries}, "
          f"latency max {max(latencies) * 1e3:.0f} ms mean {sum(latencies) / len(latencies) * 1e3:.1f} ms")


# --- serial loss ----------------------------------------------------------------------------------

def test_that_a_serial_loss_holds_the_contracted_ring_and_the_link_recovers_by_itself(make_board, make_port):
    # a payload 0.33 m wide is gripped: the ring is commanded below it and stalls against it
    board = make_board(initial_size_m=0.35, faults=SerialFaultConfig(unplug_at_s=[1.5], unplug_for_s=2.0))
    board.set_obstruction_min_size_m(0.33)
    port = make_port(board)
    link = port.link
    link.set_target_size_m(0.30)
    deadline = time.monotonic() + 1.5
    while board.cord_tension_n() < 10:  # stalled on the object, gripping it
        assert time.monotonic() < deadline, "the ring never gripped the object"
        time.sleep(0.01)
    gripped = link.wait_state().state
    assert port.available() and gripped.target_um == 300_000 and gripped.flags & p.StateFlag.SATURATED

    link.wait_for_state(ServoLinkState.RECONNECTING, 2.0)
    t_lost = time.monotonic()
    size_at_loss_m = board.size_m()
    sizes, unavailable = [], []
    while not os.path.exists(board.pty_path):
        sizes.append(board.size_m())
        unavailable.append(not port.available())
        time.sleep(0.01)
    t_replug = time.monotonic()
    assert max(sizes) <= size_at_loss_m + 1e-4  # never opened while the serial line was gone
    assert all(unavailable) and len(unavailable) > 100  # "morphing unavailable" all through the loss

    first = link.wait_state(1.0, predicate=lambda s: True)  # the first frame back
    t_back = time.monotonic()
    assert first.state.watchdog_hold and first.state.watchdog_trips == 1
    assert abs(first.state.target_um - size_at_loss_m * 1e6) < 1000  # it held where it was
    deadline = time.monotonic() + 1.0
    while not port.available():
        assert time.monotonic() < deadline, "the port stayed unavailable after the link came back"
        time.sleep(0.01)
    t_available = time.monotonic()
    link.set_target_size_m(0.34)
    assert link.wait_state(predicate=lambda s: s.target_um == 340_000).state.target_um == 340_000
    c = link.counters()
    assert c.reconnects == 1 and port.stats()["link"]["reconnects"] == 1
    assert board.serial_counters().unplugs == 1 and board.serial_counters().replugs == 1
    print(f"\n[{board.kind}] serial loss {t_replug - t_lost:.2f} s: size {size_at_loss_m * 1e3:.2f} mm at loss, "
          f"max {max(sizes) * 1e3:.2f} mm during; first frame {(t_back - t_replug) * 1e3:.0f} ms and available "
          f"{(t_available - t_replug) * 1e3:.0f} ms after replug; watchdog trips {first.state.watchdog_trips}, "
          f"reconnects {c.reconnects}")


def test_that_a_board_that_goes_silent_is_unavailable_and_commands_time_out(make_board):
    board = make_board(faults=SerialFaultConfig(drop_byte_prob=1.0, direction="to_host"))  # TX line dead
    port = ServoPortAdapter(ServoLink(ServoLinkConfig(board.pty_path, call_timeout_s=0.2)).start())
    try:
        time.sleep(0.3)
        assert port.link.state is ServoLinkState.CONNECTING and not port.available()
        assert port.measured_size_m() is None
        with pytest.raises(LinkTimeout):
            port.link.set_target_size_m(0.35)
        assert port.link.counters().retries >= 2 and port.link.counters().timeouts == 1
        # the board did get it (only its replies are lost), then held when the frames stopped
        assert board.serial_counters().to_host.dropped > 0 and board.size_m() < 0.405
    finally:
        port.close()


# --- malformed input into the firmware ------------------------------------------------------------

def raw_frame(type_: int, seq: int, payload: bytes, version: int = p.PROTOCOL_VERSION) -> bytes:
    """A frame of any payload length (encode_frame refuses oversized ones)."""
    body = bytes([version, type_, seq]) + payload
    return p.cobs_encode(body + p.crc16(body).to_bytes(2, "little")) + b"\x00"


GOOD = p.encode_message(p.SetTarget(300_000), 77)
# name: (bytes, crc errors, framing errors, rejected, error code replied)
BAD_INPUT = {
    "garbage": (bytes(random.Random(3).randrange(1, 256) for _ in range(100)) + b"\x00", 0, 1, 0, None),
    "malformed COBS": (b"\x05\x11\x00", 0, 1, 0, None),
    "truncated": (GOOD[:7] + b"\x00", 1, 0, 0, None),
    "wrong CRC": (GOOD[:-3] + bytes([GOOD[-3] ^ 0x40]) + GOOD[-2:], 1, 0, 0, None),
    "oversized": (raw_frame(p.MsgType.SET_TARGET, 78, bytes(60)), 0, 1, 0, None),
    "wrong version": (p.encode_frame(p.MsgType.SET_TARGET, 79, p.SetTarget(300_000).pack(), version=2),
                      0, 0, 1, p.ErrorCode.BAD_VERSION),
    "unknown type": (p.encode_frame(0x42, 80, b"\x01"), 0, 0, 1, p.ErrorCode.UNKNOWN_TYPE),
    "board-to-host type": (p.encode_message(p.Ack(2), 81), 0, 0, 1, p.ErrorCode.UNKNOWN_TYPE),
    "wrong length": (p.encode_frame(p.MsgType.SET_TARGET, 82, b"\xe0\x93\x04"), 0, 0, 1, p.ErrorCode.BAD_LENGTH),
    "empty frames": (b"\x00\x00\x00", 0, 0, 0, None),
}


def test_that_malformed_frames_on_the_serial_line_are_rejected_counted_and_change_nothing(board, link):
    errors = []
    board.record_sent_frames()
    before = link.wait_state().state
    for name, (data, crc, framing, rejected, code) in BAD_INPUT.items():
        replies_before = link.counters().error_replies
        prev = link.wait_state().state
        link.send_raw(b"\x00" + data)
        link.ping()  # answered: the board resynchronised and keeps running
        now = link.wait_state().state
        codes = [p.ErrorReply.unpack(f.payload).code for f in board.sent_frames() if f.type == p.MsgType.ERROR]
        board.record_sent_frames()
        got = (now.rx_crc_errors - prev.rx_crc_errors, now.rx_framing_errors - prev.rx_framing_errors,
               now.rx_rejected - prev.rx_rejected, codes, link.counters().error_replies - replies_before)
        want = (crc, framing, rejected, [code] if code else [], len(codes))
        if got != want or now.target_um != before.target_um or now.uptime_ms <= prev.uptime_ms:
            errors.append(f"{name}: counted {got}, expected {want}, target {now.target_um}")
    assert not errors, errors
    time.sleep(0.2)
    after = link.wait_state().state
    assert after.target_um == before.target_um and abs(after.size_um - before.size_um) <= 200
    assert abs(board.size_m() - 0.414) < 1e-4 and not after.watchdog_hold
