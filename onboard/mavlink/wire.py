"""MAVLink bytes → messages for datagram links, shared by the onboard link and the sim autopilot.

- :func:`parse_datagram` parses ONE UDP datagram on its own: pymavlink keeps a partial frame
  between ``parse_buffer`` calls, so a truncated frame in one datagram would swallow the start
  of the next (valid) one. Oversized datagrams are refused before parsing.
- :func:`bad_kind` names why pymavlink gave up on a frame (for counters).
- :func:`finite` checks float fields (NaN/inf never reach a controller or a motor).
"""
from __future__ import annotations

import math
from collections.abc import Iterable

from pymavlink.dialects.v20 import common as mavlink2

# A MAVLink 2 frame is at most 280 bytes; a datagram may carry several. Anything larger than
# this is not from a sane peer (and parsing it byte by byte in Python would stall a loop).
MAX_DATAGRAM_BYTES = 2048


class DatagramTooLarge(ValueError):
    pass


def reset_parser(mav: mavlink2.MAVLink) -> None:
    """Forget any partial frame buffered by pymavlink."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(mav: mavlink2.MAVLink, data: bytes, max_bytes: int = MAX_DATAGRAM_BYTES) -> list:
    """Messages in one datagram (BAD_DATA / UNKNOWN_* included, for counting; a truncated
    frame at the end becomes a BAD_DATA); the parser is reset before and after, so nothing
    carries over to the next datagram.
    :class:`DatagramTooLarge` for datagrams over ``max_bytes``; MAVError from pymavlink passes."""
    if len(data) > max_bytes:
        raise DatagramTooLarge(f"datagram of {len(data)} bytes (limit {max_bytes})")
    reset_parser(mav)
    try:
        msgs = mav.parse_buffer(data) or []
        left = bytes(mav.buf[mav.buf_index:])
        if left:   # a frame cut short: pymavlink would wait for the rest in the next datagram
            msgs.append(mavlink2.MAVLink_bad_data(bytearray(left), "truncated frame"))
        return msgs
    finally:
        reset_parser(mav)


def bad_kind(msg) -> str | None:
    """``"crc"``, ``"unknown"`` (message id not in the dialect), ``"other"`` (bad prefix,
    length, signature...), or None for a decoded message."""
    mtype = msg.get_type()
    if mtype.startswith("UNKNOWN_"):
        return "unknown"
    if mtype != "BAD_DATA":
        return None
    return "crc" if "CRC" in str(getattr(msg, "reason", "")) else "other"


def finite(*values: float | Iterable[float]) -> bool:
    """True when every value (scalars or sequences of them) is a finite number."""
    for v in values:
        if isinstance(v, (list, tuple)):
            if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                return False
        elif not (isinstance(v, (int, float)) and math.isfinite(v)):
            return False
    return True
