"""Malformed and hostile MAVLink into the sim autopilot (a running process) and into the onboard
link's reader: random bytes, truncated frames, bad CRCs, unknown ids, NaN/inf/out-of-range
fields, oversized datagrams. Everything is dropped or refused and counted; both keep working."""
import asyncio
import math
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from onboard.mavlink.config import MavlinkLinkConfig
from onboard.mavlink.link import MavlinkLink, MavlinkLinkState
from onboard.mavlink.px4 import FlightMode
from onboard.mavlink.wire import MAX_DATAGRAM_BYTES

from .conftest import free_udp_port

pytestmark = pytest.mark.hil

NAN, INF = math.nan, math.inf
GCS = mavlink2.MAVLink(None, srcSystem=245, srcComponent=190)       # posing as a ground station
AUTOPILOT = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)     # posing as the autopilot
FUZZ = settings(max_examples=1500, deadline=None, database=None, derandomize=True, phases=[Phase.generate],
                suppress_health_check=list(HealthCheck))

any_float = st.floats(width=32, allow_nan=True, allow_infinity=True)
bad_unit = st.sampled_from([NAN, INF, -INF, -0.5, 1.5, 1e30, -1e30])     # never a valid [0, 1] value
bad_param = st.sampled_from([NAN, INF, -INF, 1e30, -1e30])                 # never a valid param1 of these commands


def _cmd(command: int, p1, rest) -> bytes:
    return GCS.command_long_encode(1, 1, command, 0, p1, *rest).pack(GCS)


# Commands whose needed parameter is NaN/inf/out of range (→ DENIED), or unknown ids (→ UNSUPPORTED).
bad_commands = st.one_of(
    st.builds(_cmd, st.sampled_from([400, 176, 511, 512, 187]), bad_param, st.lists(any_float, min_size=6, max_size=6)),
    st.builds(lambda p7, rest: _cmd(22, NAN, [*rest, p7]), st.sampled_from([INF, -INF, 1e9]),
              st.lists(any_float, min_size=5, max_size=5)),
    st.builds(_cmd, st.integers(31000, 39999), any_float, st.lists(any_float, min_size=6, max_size=6)),
)
# Setpoints that must be refused: NaN/inf/out-of-range thrust, controls or rates.
bad_setpoints = st.one_of(
    st.builds(lambda mask, q, rates, thrust: GCS.set_attitude_target_encode(0, 1, 1, mask, q, *rates, thrust).pack(GCS),
              st.sampled_from([0, 128, 7 | 128]), st.lists(any_float, min_size=4, max_size=4),
              st.lists(any_float, min_size=3, max_size=3), bad_unit),
    st.builds(lambda i, bad, controls: GCS.set_actuator_control_target_encode(
        0, 0, 1, 1, [*controls[:i], bad, *controls[i + 1:]]).pack(GCS),
        st.integers(0, 3), bad_unit, st.lists(any_float, min_size=8, max_size=8)),
)
# State messages with non-finite fields, as if from the autopilot (for the onboard reader).
bad_states = st.one_of(
    st.builds(lambda x, q: AUTOPILOT.odometry_encode(1, 1, 12, x[0], x[1], x[2], q, 0, 0, 0, 0, 0, 0, [NAN] * 21,
                                                     [NAN] * 21, 0, 6, 100).pack(AUTOPILOT),
              st.lists(st.sampled_from([NAN, INF, 0.0]), min_size=3, max_size=3).filter(lambda x: not all(map(math.isfinite, x))),
              st.lists(any_float, min_size=4, max_size=4)),
    st.builds(lambda v: AUTOPILOT.local_position_ned_encode(1, v, 0, 0, 0, 0, 0).pack(AUTOPILOT), st.sampled_from([NAN, INF])),
    st.builds(lambda: AUTOPILOT.attitude_quaternion_encode(1, 0, 0, 0, 0, 0, 0, 0).pack(AUTOPILOT)),
)
valid_frames = st.sampled_from([
    GCS.heartbeat_encode(6, 8, 0, 0, 4).pack(GCS),
    GCS.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(GCS),
    AUTOPILOT.odometry_encode(1, 1, 12, 0, 0, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [NAN] * 21, [NAN] * 21,
                              0, 6, 100).pack(AUTOPILOT),
])


def _flip(frame: bytes, i: int, bit: int) -> bytes:
    b = bytearray(frame)
    i = 10 + i % (len(b) - 10)                     # payload or CRC: the header still parses
    b[i] ^= 1 << bit
    return bytes(b)


def _unknown(msgid: int, payload: bytes) -> bytes:
    header = bytes([0xFD, len(payload), 0, 0, 0, 245, 190, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
    return header + payload + b"\x00\x00"


junk = st.one_of(
    st.binary(max_size=400),                                                   # random bytes
    st.builds(lambda f, n: f[:max(1, n % len(f))], valid_frames, st.integers(1, 300)),   # truncated
    st.builds(_flip, valid_frames, st.integers(0, 300), st.integers(0, 7)),    # bad CRC
    st.builds(_unknown, st.integers(0xF00000, 0xFFFFFF), st.binary(max_size=60)),   # unknown message id
    st.builds(lambda f, n: f * (MAX_DATAGRAM_BYTES // len(f) + n), valid_frames, st.integers(1, 60)),   # oversized
)


def datagrams(hostile):
    one = st.one_of(junk, hostile)
    return st.one_of(one, st.lists(one, min_size=2, max_size=4).map(b"".join))


def fuzz(send, hostile) -> int:
    sent = 0

    @FUZZ
    @given(datagrams(hostile))
    def run(datagram: bytes) -> None:
        nonlocal sent
        send(datagram)
        sent += 1

    run()
    return sent


def test_that_a_flying_sim_survives_thousands_of_fuzzed_datagrams_and_still_answers(sim_vehicle):
    sim = sim_vehicle({"autopilot": {"takeoff_altitude_m": 1.0}})
    with MavlinkLink(MavlinkLinkConfig(url=sim.onboard_url)) as link, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
        link.wait_connected(10.0)
        link.arm(timeout_s=2.0)
        link.takeoff(timeout_s=2.0)
        sim.wait_status(lambda s: s["mode"] == "AUTO_LOITER" and s["pos_enu_m"][2] > 0.9, 8.0, "hover")
        fuzzer.bind(("127.0.0.1", 0))
        fuzzer.setblocking(False)
        ports = [sim.bind_port("onboard"), sim.bind_port("gcs")]
        peer_before = sim.status()["links"]["onboard"]["peer"]

        def send(datagram: bytes) -> None:
            for port in ports:
                fuzzer.sendto(datagram, ("127.0.0.1", port))
            time.sleep(0.0005)

        t0 = time.monotonic()
        sent = fuzz(send, st.one_of(bad_commands, bad_setpoints))
        fuzz_s = time.monotonic() - t0
        time.sleep(0.3)
        st_ = sim.status()
        assert sim.process.alive() and sent >= 1500
        assert st_["mode"] == "AUTO_LOITER" and st_["armed"] and not st_["crashed"]
        assert st_["pos_enu_m"][2] == pytest.approx(1.0, abs=0.2) and st_["tilt_deg"] < 10
        assert st_["loop"]["nonfinite_commands"] == 0 and st_["counters"]["handler_errors"] == 0
        c = st_["counters"]
        for key in ("rx_bad_crc", "rx_unknown_msgid", "rx_oversized", "rx_rejected", "rx_bad_other",
                    "commands_unsupported"):
            assert c[key] > 0, key
        assert st_["links"]["onboard"]["peer"] == peer_before        # junk never redirects telemetry
        results = acks_received(fuzzer)
        assert results.get(mavlink2.MAV_RESULT_DENIED, 0) > 20 and results.get(mavlink2.MAV_RESULT_UNSUPPORTED, 0) > 20
        link.set_mode(FlightMode.AUTO_LOITER, timeout_s=2.0)            # pymavlink still gets answers
        assert link.stats().state_age_s < 0.1
    assert asyncio.run(mavsdk_reads_position(sim.gcs_url_mavsdk)) == pytest.approx(-1.0, abs=0.2)
    print(f"fuzz: {sent} datagrams x 2 ports in {fuzz_s:.1f} s; counters {c}")


def acks_received(sock) -> dict[int, int]:
    """COMMAND_ACK results that came back to the fuzzer (replies go to the sender)."""
    mav = mavlink2.MAVLink(None)
    results: dict[int, int] = {}
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return results
        for m in mav.parse_buffer(data) or []:
            if m.get_type() == "COMMAND_ACK":
                results[m.result] = results.get(m.result, 0) + 1


async def mavsdk_reads_position(url: str) -> float:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=10.0)

        async def first():
            async for pv in TelemetryAsync(system).subscribe_position_velocity_ned():
                return pv.position.down_m
        return await asyncio.wait_for(first(), 5.0)


class FakeAutopilot:
    """Heartbeat (2 Hz) and ODOMETRY (50 Hz) at a fixed pose, from its own socket."""

    POS_NED_M = (1.0, 2.0, -3.0)

    def __init__(self, port: int):
        self.port = port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(2.0)
        self.sock.close()

    def _run(self):
        i = 0
        while not self.stop.wait(0.02):
            msgs = [self.mav.odometry_encode(i * 20000, 1, 12, *self.POS_NED_M, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                             [NAN] * 21, [NAN] * 21, 0, 6, 100)]
            if i % 25 == 0:
                msgs.append(self.mav.heartbeat_encode(2, 12, 1, FlightMode.POSCTL.custom_mode, 3))
            for m in msgs:
                self.sock.sendto(m.pack(self.mav), ("127.0.0.1", self.port))
            i += 1


def test_that_the_onboard_links_reader_survives_fuzzed_datagrams_and_keeps_a_finite_state():
    port = free_udp_port()
    with MavlinkLink(MavlinkLinkConfig(url=f"udpin:127.0.0.1:{port}")) as link, FakeAutopilot(port) as ap, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fuzzer:
        link.wait_connected(5.0)
        fuzzer.bind(("127.0.0.1", 0))
        fuzzer.setblocking(False)

        def send(datagram: bytes) -> None:
            fuzzer.sendto(datagram, ("127.0.0.1", port))
            time.sleep(0.0003)

        sent = fuzz(send, bad_states)
        time.sleep(0.2)
        assert link.state == MavlinkLinkState.CONNECTED and sent >= 1500
        est = link.state_estimate()
        assert np.all(np.isfinite(est.vector()))
        np.testing.assert_allclose(est.pos_enu_m, [2.0, 1.0, 3.0])          # the real autopilot's pose
        s = link.stats()
        for key in ("bad_crc", "unknown_msgid", "oversized", "rejected_values", "bad_data"):
            assert getattr(s, key) > 0, key
        assert s.handler_errors == 0 and s.state_age_s < 0.1
        with pytest.raises(BlockingIOError):
            fuzzer.recv(65535)                                              # our traffic never went to the fuzzer
        ap.sock.settimeout(2.0)
        assert ap.sock.recv(65535)                                          # ... but to the autopilot
    print(f"onboard fuzz: {sent} datagrams; stats {s}")
