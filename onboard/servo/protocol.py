"""Servo-link wire format, the Python twin of ``firmware_servo/core/proto.c``.

Pure codec, no I/O. Spec: ``firmware_servo/PROTOCOL.md``; both implementations are held
together by ``firmware_servo/test_vectors.json``. Wire values are integers with their unit
in the name (``size_um``, ``sigma_ms``); SI properties are provided for convenience.
"""
from __future__ import annotations

import dataclasses
import enum
import struct
from dataclasses import dataclass
from typing import ClassVar

from onboard.errors import ProtocolError
from onboard.servo.model import SERVO_MODEL

PROTOCOL_VERSION = 1
MAX_PAYLOAD = 48
FRAME_OVERHEAD = 5  # version, type, seq, crc16
MAX_DECODED = MAX_PAYLOAD + FRAME_OVERHEAD
MAX_ENCODED = MAX_DECODED + 1  # COBS bytes before the 0x00 delimiter
SIZE_HARD_MIN_UM = 284_000  # S size
SIZE_HARD_MAX_UM = 414_000  # L size


class MsgType(enum.IntEnum):
    PING = 0x01
    SET_TARGET = 0x02
    GET_CONFIG = 0x03
    SET_CONFIG = 0x04
    GET_VERSION = 0x05
    ACK = 0x80
    PONG = 0x81
    CONFIG = 0x83
    VERSION = 0x85
    STATE = 0x90
    ERROR = 0xEE


class ErrorCode(enum.IntEnum):
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    OUT_OF_RANGE = 3
    BAD_CONFIG = 4
    BAD_VERSION = 5


class StateFlag(enum.IntFlag):
    WATCHDOG = 0x01
    HAS_TARGET = 0x02
    SATURATED = 0x04
    SENSOR_FAULT = 0x08
    AT_TARGET = 0x10


class ParseError(enum.Enum):
    """Why the bytes up to a delimiter were dropped (the parser then resynchronises)."""

    OVERFLOW = "overflow"
    COBS = "cobs"
    SHORT = "short"
    CRC = "crc"
    VERSION = "version"


class ServoErrorReply(ProtocolError):
    """The board answered a request with an error reply."""

    def __init__(self, code: int, request_type: int):
        self.code = code
        self.request_type = request_type
        try:
            name = ErrorCode(code).name
        except ValueError:
            name = str(code)
        super().__init__(f"servo board rejected request 0x{request_type:02x}: {name}")


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    out = bytearray([0])
    code_pos, code = 0, 1
    for i, b in enumerate(data):
        if b:
            out.append(b)
            code += 1
        if b == 0 or (code == 0xFF and i + 1 < len(data)):
            out[code_pos] = code
            code_pos, code = len(out), 1
            out.append(0)
    out[code_pos] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Decode one COBS block (no delimiter); None if malformed."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        i += 1
        if code == 0 or i + code - 1 > n:
            return None
        chunk = data[i : i + code - 1]
        if 0 in chunk:
            return None
        out += chunk
        i += code - 1
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes = b""
    version: int = PROTOCOL_VERSION


def encode_frame(type_: int, seq: int, payload: bytes = b"", version: int = PROTOCOL_VERSION) -> bytes:
    """Wire bytes of one frame, including the trailing 0x00."""
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    raw = bytes([version & 0xFF, type_ & 0xFF, seq & 0xFF]) + payload
    return cobs_encode(raw + struct.pack("<H", crc16(raw))) + b"\x00"


def _decode_block(block: bytes) -> Frame | ParseError:
    raw = cobs_decode(block)
    if raw is None:
        return ParseError.COBS
    if len(raw) < FRAME_OVERHEAD:
        return ParseError.SHORT
    if crc16(raw[:-2]) != struct.unpack_from("<H", raw, len(raw) - 2)[0]:
        return ParseError.CRC
    return Frame(type=raw[1], seq=raw[2], payload=bytes(raw[3:-2]), version=raw[0])


class StreamParser:
    """Byte-stream parser with the same semantics as the C one, event for event.

    ``feed`` returns a list of events: a :class:`Frame` (version checked by the caller via
    ``frame.version``; a wrong version is reported as ``(ParseError.VERSION, frame)``) or a
    :class:`ParseError`.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._discarding = False

    def feed(self, data: bytes) -> list[Frame | ParseError | tuple[ParseError, Frame]]:
        events: list = []
        for b in data:
            if b == 0:
                block, was_discarding = bytes(self._buf), self._discarding
                self._buf.clear()
                self._discarding = False
                if was_discarding or not block:
                    continue
                ev = _decode_block(block)
                if isinstance(ev, Frame) and ev.version != PROTOCOL_VERSION:
                    ev = (ParseError.VERSION, ev)
                events.append(ev)
            elif not self._discarding:
                if len(self._buf) >= MAX_ENCODED:
                    self._buf.clear()
                    self._discarding = True
                    events.append(ParseError.OVERFLOW)
                else:
                    self._buf.append(b)
        return events


# --- messages ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    TYPE: ClassVar[MsgType]
    FORMAT: ClassVar[str] = "<"

    def pack(self) -> bytes:
        return struct.pack(self.FORMAT, *dataclasses.astuple(self))

    @classmethod
    def unpack(cls, payload: bytes):
        if len(payload) != struct.calcsize(cls.FORMAT):
            raise ProtocolError(f"{cls.__name__}: payload of {len(payload)} bytes, expected "
                                f"{struct.calcsize(cls.FORMAT)}")
        return cls(*struct.unpack(cls.FORMAT, payload))


@dataclass(frozen=True)
class Ping(Message):
    TYPE = MsgType.PING
    FORMAT = "<I"
    token: int


@dataclass(frozen=True)
class Pong(Message):
    TYPE = MsgType.PONG
    FORMAT = "<I"
    token: int


@dataclass(frozen=True)
class SetTarget(Message):
    TYPE = MsgType.SET_TARGET
    FORMAT = "<I"
    target_um: int


@dataclass(frozen=True)
class GetConfig(Message):
    TYPE = MsgType.GET_CONFIG


@dataclass(frozen=True)
class GetVersion(Message):
    TYPE = MsgType.GET_VERSION


@dataclass(frozen=True)
class Ack(Message):
    TYPE = MsgType.ACK
    FORMAT = "<B"
    acked_type: int


@dataclass(frozen=True)
class ErrorReply(Message):
    TYPE = MsgType.ERROR
    FORMAT = "<BB"
    code: int
    request_type: int


@dataclass(frozen=True)
class BoardConfig(Message):
    """The board's configuration (P law, limits, calibration). SET_CONFIG / CONFIG payload."""

    TYPE = MsgType.CONFIG
    FORMAT = "<HIIIHHHHH"
    sigma_ms: int = SERVO_MODEL.sigma_ms            # defaults: onboard/servo/model.py (= board_config.h)
    size_min_um: int = SIZE_HARD_MIN_UM
    size_max_um: int = SIZE_HARD_MAX_UM
    rate_max_um_s: int = SERVO_MODEL.max_rate_um_s
    adc_at_min: int = 102
    adc_at_max: int = 921
    pulse_neutral_us: int = 1500
    pulse_span_us: int = 500
    watchdog_ms: int = 250

    @property
    def sigma_s(self) -> float:
        return self.sigma_ms * 1e-3

    @property
    def watchdog_s(self) -> float:
        return self.watchdog_ms * 1e-3


@dataclass(frozen=True)
class SetConfig(BoardConfig):
    TYPE = MsgType.SET_CONFIG


@dataclass(frozen=True)
class Version(Message):
    TYPE = MsgType.VERSION
    protocol_version: int
    firmware_version: str

    def pack(self) -> bytes:
        return bytes([self.protocol_version]) + self.firmware_version.encode("ascii")

    @classmethod
    def unpack(cls, payload: bytes) -> "Version":
        if not payload:
            raise ProtocolError("Version: empty payload")
        return cls(payload[0], payload[1:].decode("ascii", errors="replace"))


@dataclass(frozen=True)
class State(Message):
    """STATE telemetry (50 Hz). Counters wrap at 65536."""

    TYPE = MsgType.STATE
    FORMAT = "<IIhHHBHHHHHHHI"
    size_um: int
    target_um: int
    servo_cmd_permille: int
    pulse_us: int
    adc_raw: int
    flags: int
    rx_frames: int
    rx_crc_errors: int
    rx_framing_errors: int
    rx_rejected: int
    watchdog_trips: int
    loop_overruns: int
    tx_dropped: int
    uptime_ms: int

    @property
    def size_m(self) -> float:
        return self.size_um * 1e-6

    @property
    def target_m(self) -> float:
        return self.target_um * 1e-6

    @property
    def uptime_s(self) -> float:
        return self.uptime_ms * 1e-3

    @property
    def flag_set(self) -> StateFlag:
        return StateFlag(self.flags & 0x1F)

    @property
    def watchdog_hold(self) -> bool:
        return bool(self.flags & StateFlag.WATCHDOG)


MESSAGES: dict[int, type[Message]] = {
    cls.TYPE: cls
    for cls in (Ping, Pong, SetTarget, GetConfig, GetVersion, Ack, ErrorReply, BoardConfig,
                SetConfig, Version, State)
}


def encode_message(msg: Message, seq: int) -> bytes:
    return encode_frame(msg.TYPE, seq, msg.pack())


def decode_message(frame: Frame) -> Message:
    cls = MESSAGES.get(frame.type)
    if cls is None:
        raise ProtocolError(f"unknown message type 0x{frame.type:02x}")
    return cls.unpack(frame.payload)
