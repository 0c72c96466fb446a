"""Bad input on Zenoh, fuzzed with hypothesis over real loopback sessions.

``RINGROTOR_FUZZ_EXAMPLES`` sets the number of examples per test (default 300, fast enough for
``make test``; use 10000+ for a soak). Every payload is checked against a local reference
verdict (decode + validate), so a payload that happens to be valid is expected to pass.
"""
from __future__ import annotations

import os
import threading

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from onboard.comms import GroundStation, free_tcp_port, loopback_config, open_session
from onboard.comms.vehicle import MAX_ESTOP_BYTES
from onboard.errors import ProtocolError
from onboard.interface import (
    MAX_MISSION_BYTES, EStop, Event, EventKind, Goto, Hold, Land, Mission, Takeoff, Telemetry,
    decode, encode, keys, validate_mission,
)
from onboard.interface.schemas import one_line

from .conftest import wait_for

EXAMPLES = int(os.environ.get("RINGROTOR_FUZZ_EXAMPLES", "300"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=False,
                suppress_health_check=list(HealthCheck))
GOOD = Mission("good", [Takeoff(1.0), Goto((1.0, 0.0, 1.0)), Hold(2.0), Land()])
GOOD_DICT = msgspec.to_builtins(GOOD)
_ENC = msgspec.msgpack.encode

# ----------------------------------------------------------------------------- strategies
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=20),
                    st.binary(max_size=20))
builtins = st.recursive(scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=5), st.dictionaries(st.text(max_size=12), kids, max_size=5)),
    max_leaves=30)
field_names = st.sampled_from(["schema_version", "mission_id", "steps", "type", "altitude_m",
                               "pos_enu_m", "duration_s", "reason", "vehicle_id", "t_s", "kind"])


def _nested(depth: int, kind: str) -> bytes:
    """``depth`` nested 1-element arrays or maps, as raw msgpack."""
    return (b"\x91" if kind == "array" else b"\x81\xa1k") * depth + b"\xc0"


def _mission_with(field: str, raw_value: bytes) -> bytes:
    """A mission map whose ``field`` holds raw msgpack bytes (nesting msgspec would refuse)."""
    head = {k: v for k, v in GOOD_DICT.items() if k != field}
    return bytes([0x80 | (len(head) + 1)]) + b"".join(_ENC(k) + _ENC(v) for k, v in head.items()) \
        + _ENC(field) + raw_value


@st.composite
def mutated_missions(draw) -> bytes:
    """A valid mission with one field replaced, dropped or added, or one step mangled."""
    doc = msgspec.to_builtins(GOOD)
    action = draw(st.sampled_from(["replace", "drop", "add", "step", "version"]))
    if action == "replace":
        doc[draw(st.sampled_from(sorted(doc)))] = draw(builtins)
    elif action == "drop":
        doc.pop(draw(st.sampled_from(sorted(doc))))
    elif action == "add":
        doc[draw(field_names | st.text(max_size=10))] = draw(builtins)
    elif action == "step":
        i = draw(st.integers(0, len(doc["steps"]) - 1))
        doc["steps"][i][draw(field_names)] = draw(builtins)
    else:
        doc["schema_version"] = draw(st.integers(-2**63, 2**63 - 1).filter(lambda v: v != 1))
    return _ENC(doc)


deep = st.builds(_nested, st.integers(10, 20_000), st.sampled_from(["array", "map"]))
oversized = st.one_of(
    st.integers(MAX_MISSION_BYTES - 100, 2 * MAX_MISSION_BYTES).map(
        lambda n: _ENC({**GOOD_DICT, "description": "x" * n})),  # valid but too big
    st.integers(MAX_MISSION_BYTES // 3 + 1, MAX_MISSION_BYTES).map(
        lambda d: _nested(d, "map")),  # too big AND too deep: the size must be the reason
)
bad_missions = st.one_of(
    st.binary(max_size=512), builtins.map(_ENC), mutated_missions(), deep,
    st.tuples(st.sampled_from(["steps", "mission_id", "description"]), deep).map(
        lambda a: _mission_with(*a)),
    oversized,
)


def mission_verdict(payload: bytes) -> list[str]:
    """What the vehicle must answer: its reasons, [] for an acceptable mission."""
    try:
        return [one_line(r) for r in validate_mission(decode(payload, Mission, MAX_MISSION_BYTES))]
    except ProtocolError as exc:
        return [str(exc)]


# ----------------------------------------------------------------------------- tests
def test_that_the_mission_queryable_answers_any_garbage_with_a_clear_reason(vehicles, station_for):
    v = vehicles("v1")
    gs = station_for(v)
    sent, accepted = [0], [0]

    @FUZZ
    @given(bad_missions)
    def check(payload: bytes) -> None:
        expected = mission_verdict(payload)
        before = len(v.missions)
        reply = gs.send_mission_bytes("v1", payload, timeout_s=5.0)
        sent[0] += 1
        assert reply.vehicle_id == "v1"
        assert reply.reasons == expected
        assert reply.accepted is not expected
        assert all(r and "\n" not in r for r in reply.reasons)
        if len(payload) > MAX_MISSION_BYTES:  # refused before decoding: one reason, the size
            assert len(reply.reasons) == 1 and "exceeds the 65536-byte limit" in reply.reasons[0]
        assert len(v.missions) == before + (not expected)  # the handler saw only good ones
        accepted[0] += not expected

    check()
    print(f"mission queryable: {sent[0]} payloads, {accepted[0]} valid")
    assert sent[0] >= EXAMPLES  # hypothesis ran them all (it never exhausts these strategies)
    assert v.endpoint.counters["missions"] == sent[0]
    assert v.endpoint.counters["rejected"] == sent[0] - accepted[0]
    assert gs.send_mission("v1", GOOD, timeout_s=2.0).accepted  # it keeps serving


estop_payloads = st.one_of(
    st.binary(max_size=256), builtins.map(_ENC), deep,
    st.builds(EStop, st.text(max_size=40), st.text(max_size=20)).map(encode),
    st.integers(MAX_ESTOP_BYTES + 1, 4 * MAX_ESTOP_BYTES).map(
        lambda n: encode(EStop(reason="x" * n))),  # a valid e-stop, too big to decode
)


def test_that_any_sample_on_an_estop_key_stops_the_vehicle_and_bad_ones_are_counted(
        vehicles, station_for):
    import zenoh

    v = vehicles("v1")
    gs = station_for(v)
    pub = gs.session.declare_publisher(keys.estop("v1"), congestion_control=zenoh.CongestionControl.BLOCK,
                                       reliability=zenoh.Reliability.RELIABLE)
    counts = {"sent": 0, "bad": 0}
    try:
        wait_for(lambda: pub.matching_status.matching, what="the vehicle's e-stop subscriber")

        @FUZZ
        @given(estop_payloads)
        def check(payload: bytes) -> None:
            try:
                decode(payload, EStop, MAX_ESTOP_BYTES)
            except ProtocolError:
                counts["bad"] += 1
            pub.put(payload)
            counts["sent"] += 1

        check()
        print(f"e-stop: {counts['sent']} samples, {counts['bad']} undecodable")
        assert counts["sent"] >= EXAMPLES
        wait_for(lambda: len(v.estops) == counts["sent"], 10.0, "every e-stop")
    finally:
        pub.undeclare()
    assert v.endpoint.counters["estops"] == counts["sent"]
    assert v.endpoint.counters["bad_estops"] == counts["bad"] > 0
    assert all(isinstance(m, EStop) for m in v.estops)
    assert gs.send_mission("v1", GOOD, timeout_s=2.0).accepted


stream_payloads = st.one_of(
    st.binary(max_size=256), builtins.map(_ENC), deep,
    st.builds(Telemetry, st.just("v1"), st.floats()).map(encode),
    st.builds(Event, st.just("v1"), st.sampled_from(EventKind), st.floats(),
              data=st.dictionaries(st.text(max_size=5), builtins, max_size=3)).map(encode),
    st.integers(64 * 1024 + 1, 128 * 1024).map(  # oversized: dropped undecoded
        lambda n: encode(Event("v1", EventKind.FAULT, 0.0, message="x" * n))),
)


def test_that_bad_telemetry_and_events_are_dropped_and_counted_on_the_ground_station():
    """A rogue vehicle session publishes garbage on both streams; the GS keeps every valid
    message, drops and counts the rest, and its callbacks never see a bad one."""
    import zenoh

    port = free_tcp_port()
    rogue = open_session(loopback_config(port))
    got: list = []
    lock = threading.Lock()

    def keep(msg) -> None:
        with lock:
            got.append(msg)

    expected = {"telemetry": [0, 0], "events": [0, 0]}  # [valid, bad]
    try:
        with GroundStation(loopback_config(None, (port,))) as gs:
            gs.subscribe_telemetry("v1", keep)
            gs.subscribe_events("v1", keep)
            pubs = {name: rogue.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK,
                                                  reliability=zenoh.Reliability.RELIABLE)
                    for name, key in (("telemetry", keys.telemetry("v1")), ("events", keys.events("v1")))}
            try:
                wait_for(lambda: all(p.matching_status.matching for p in pubs.values()),
                         what="the GS subscribers")

                @FUZZ
                @given(st.sampled_from(["telemetry", "events"]), stream_payloads)
                def check(stream: str, payload: bytes) -> None:
                    cls = Telemetry if stream == "telemetry" else Event
                    try:
                        decode(payload, cls, 64 * 1024)
                        expected[stream][0] += 1
                    except ProtocolError:
                        expected[stream][1] += 1
                    pubs[stream].put(payload)

                check()
                total = sum(a + b for a, b in expected.values())
                print(f"streams: {total} samples, [valid, bad] = {expected}")
                assert total >= EXAMPLES
                wait_for(lambda: len(got) + gs.decode_errors == total, 10.0, "every sample")
            finally:
                for p in pubs.values():
                    p.undeclare()
            assert gs.dropped == {k: bad for k, (_, bad) in expected.items()}
    finally:
        rogue.close()
    assert sum(isinstance(m, Telemetry) for m in got) == expected["telemetry"][0]
    assert sum(isinstance(m, Event) for m in got) == expected["events"][0]
    assert expected["telemetry"][1] > 0 and expected["events"][1] > 0


@pytest.mark.parametrize("cls", [Mission, Telemetry, Event, EStop])
def test_that_the_decoders_only_ever_raise_protocol_errors(cls):
    @FUZZ
    @given(st.one_of(st.binary(max_size=256), builtins.map(_ENC), deep, mutated_missions()))
    def check(payload: bytes) -> None:
        try:
            assert isinstance(decode(payload, cls, 64 * 1024), cls)
        except ProtocolError as exc:
            assert str(exc) and "\n" not in str(exc)

    check()
