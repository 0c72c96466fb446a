"""ctypes binding of the firmware core built as a host shared library, and where builds live.

Build outputs come from ``make -C firmware_servo all host`` (under ``firmware_servo/build``;
override with the environment variable RINGROTOR_SERVO_BUILD).
"""
from __future__ import annotations

import ctypes
import functools
import os
from pathlib import Path

from onboard.errors import RingRotorError

FIRMWARE_DIR = Path(__file__).resolve().parents[2] / "firmware_servo"
STATE_LEN = 33


class BuildMissing(RingRotorError):
    """A firmware build output is missing: run `make -C firmware_servo all host`."""


def build_dir() -> Path:
    return Path(os.environ.get("RINGROTOR_SERVO_BUILD", FIRMWARE_DIR / "build"))


def firmware_version() -> str:
    """The version string the firmware embeds (from firmware_servo/VERSION)."""
    return (FIRMWARE_DIR / "VERSION").read_text().strip()


def firmware_elf() -> Path:
    return build_dir() / "servo_fw.elf"


def simavr_host_program() -> Path:
    return build_dir() / "host" / "servo_simavr_host"


def require(path: Path) -> Path:
    if not path.exists():
        raise BuildMissing(f"{path} is missing: run `make -C {FIRMWARE_DIR} all host`")
    return path


@functools.lru_cache(maxsize=1)
def load_library() -> ctypes.CDLL:
    lib = ctypes.CDLL(str(require(build_dir() / "host" / "libservo_core.so")))
    vp, u8p, sz = ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint8), ctypes.c_size_t
    sigs = {
        "sch_board_new": (vp, []),
        "sch_board_free": (None, [vp]),
        "sch_board_rx": (None, [vp, ctypes.c_char_p, sz]),
        "sch_board_step": (None, [vp, ctypes.c_uint16]),
        "sch_board_pulse_us": (ctypes.c_uint16, [vp]),
        "sch_board_take_tx": (sz, [vp, ctypes.c_char_p, sz]),
        "sch_board_state": (None, [vp, ctypes.c_char_p]),
        "sch_version": (ctypes.c_char_p, []),
        "sch_parser_new": (vp, []),
        "sch_parser_free": (None, [vp]),
        "sch_parser_feed": (ctypes.c_int, [vp, ctypes.c_uint8, u8p]),
        "sch_frame_encode": (sz, [ctypes.c_uint8, ctypes.c_uint8, ctypes.c_char_p, sz, ctypes.c_char_p, sz]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


class _CObject:
    """A C object of the core library: ``sch_<kind>_new`` at construction, ``sch_<kind>_free`` at
    close (or when garbage-collected)."""

    KIND = ""

    def __init__(self) -> None:
        self._lib = load_library()
        self._h = getattr(self._lib, f"sch_{self.KIND}_new")()
        if not self._h:
            raise MemoryError(f"sch_{self.KIND}_new")

    def close(self) -> None:
        if getattr(self, "_h", None):   # also when __init__ failed half-way
            getattr(self._lib, f"sch_{self.KIND}_free")(self._h)
            self._h = None

    def __del__(self) -> None:
        self.close()


class CoreBoard(_CObject):
    """One instance of the firmware core (C): bytes in, control steps, pulse and bytes out."""

    KIND = "board"

    def __init__(self) -> None:
        super().__init__()
        self._tx = ctypes.create_string_buffer(4096)
        self._state = ctypes.create_string_buffer(STATE_LEN)

    def rx(self, data: bytes) -> None:
        self._lib.sch_board_rx(self._h, data, len(data))

    def step(self, adc_raw: int) -> None:
        self._lib.sch_board_step(self._h, adc_raw)

    def pulse_us(self) -> int:
        return self._lib.sch_board_pulse_us(self._h)

    def take_tx(self) -> bytes:
        n = self._lib.sch_board_take_tx(self._h, self._tx, len(self._tx))
        return self._tx.raw[:n]

    def state_payload(self) -> bytes:
        self._lib.sch_board_state(self._h, self._state)
        return self._state.raw

    def version(self) -> str:
        return self._lib.sch_version().decode()


class CoreParser(_CObject):
    """The C stream parser alone (for differential fuzzing against the Python parser)."""

    KIND = "parser"

    def __init__(self) -> None:
        super().__init__()
        self._out = (ctypes.c_uint8 * 64)()

    def feed_byte(self, b: int) -> tuple[int, tuple[int, int, int, bytes] | None]:
        """(result code, (version, type, seq, payload) for frames and version errors)."""
        r = self._lib.sch_parser_feed(self._h, b, self._out)
        if r in (1, -5):
            o = bytes(self._out)
            return r, (o[0], o[1], o[2], o[4 : 4 + o[3]])
        return r, None


def encode_frame_c(type_: int, seq: int, payload: bytes) -> bytes:
    lib = load_library()
    out = ctypes.create_string_buffer(128)
    n = lib.sch_frame_encode(type_, seq, payload, len(payload), out, len(out))
    return out.raw[:n]
