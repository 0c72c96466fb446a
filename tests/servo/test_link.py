"""Host-side link behaviour on pyserial's loop:// transport: every byte written is read back,
so the test plays the board by writing board frames with send_raw()."""
import threading
import time

import pytest

from onboard.errors import ConfigError, LinkError, LinkTimeout
from onboard.servo import protocol as p
from onboard.servo.link import ServoLink, ServoLinkConfig, ServoLinkState

STATE = p.State(300_000, 300_000, 0, 1500, 234, 0x12, 0, 0, 0, 0, 0, 0, 0, 1000)


@pytest.fixture
def loop_link():
    threads = set(threading.enumerate())
    link = ServoLink(ServoLinkConfig("loop://", keepalive_period_s=None, call_timeout_s=0.2)).start()
    try:
        deadline = time.monotonic() + 2.0
        while True:  # wait for the reader thread to open the port, then "boot the board"
            try:
                link.send_raw(p.encode_message(STATE, 0))
                break
            except LinkError:
                assert time.monotonic() < deadline
                time.sleep(0.01)
        link.wait_for_state(ServoLinkState.CONNECTED, 1.0)
        yield link
    finally:
        link.close()
        assert link.state is ServoLinkState.CLOSED
        assert set(threading.enumerate()) <= threads, "reader thread not joined"


def test_that_frames_corrupted_on_the_way_to_the_host_are_counted_and_skipped(loop_link):
    good = p.encode_message(STATE, 7)
    bad = bytearray(good)
    bad[6] ^= 0x01
    loop_link.send_raw(bytes(bad) + b"\x07" * 70 + b"\x00" + b"\x05\x11\x00" + good)
    sample = loop_link.wait_state(1.0, predicate=lambda s: True)
    assert sample.seq == 7 and sample.state == STATE
    c = loop_link.counters()
    assert (c.crc_errors, c.framing_errors, c.resyncs) == (1, 2, 3)
    assert c.telemetry_gaps == 6  # seq 0 then 7


def test_that_a_request_without_a_reply_times_out_and_is_counted(loop_link):
    with pytest.raises(LinkTimeout):
        loop_link.ping(timeout_s=0.1)  # only its own PING comes back, never a PONG
    assert loop_link.counters().timeouts == 1


def test_that_state_subscribers_and_callbacks_get_every_sample():
    got = []
    link = ServoLink(ServoLinkConfig("loop://", keepalive_period_s=None), on_state=got.append).start()
    try:
        q = link.subscribe(maxsize=2)
        deadline = time.monotonic() + 2.0
        while link.state is not ServoLinkState.CONNECTED:
            assert time.monotonic() < deadline
            try:
                link.send_raw(p.encode_message(STATE, 0))
            except LinkError:
                pass
            time.sleep(0.02)
        for seq in (1, 2, 3):
            link.send_raw(p.encode_message(STATE, seq))
        link.wait_state(1.0, predicate=lambda s: True)
        time.sleep(0.1)
        assert [s.seq for s in got][-3:] == [1, 2, 3]
        assert [q.get_nowait().seq for _ in range(2)] == [2, 3]  # oldest dropped when full
    finally:
        link.close()


def test_that_invalid_link_settings_name_the_field():
    with pytest.raises(ConfigError, match="call_timeout_s"):
        ServoLinkConfig("loop://", call_timeout_s=0)
    with pytest.raises(ConfigError, match="bogus"):
        ServoLinkConfig.from_mapping({"port_url": "/dev/ringservo", "bogus": 1})
    with pytest.raises(ConfigError, match="reopen_after_silence_s"):
        ServoLinkConfig("loop://", reopen_after_silence_s=-1.0)
    assert ServoLinkConfig("loop://", reopen_after_silence_s=None).reopen_after_silence_s is None
    assert ServoLinkConfig.from_mapping({"port_url": "/dev/ringservo"}).baudrate == 115200


def test_that_a_closed_link_cannot_be_reopened_and_an_absent_device_times_out(tmp_path):
    link = ServoLink(ServoLinkConfig(str(tmp_path / "no-such-tty")))
    with pytest.raises(LinkTimeout):
        link.open(timeout_s=0.3)
    assert link.state is ServoLinkState.CLOSED
    assert link.counters().open_failures >= 2  # retried every reconnect_period_s
    with pytest.raises(LinkError):
        link.open()
