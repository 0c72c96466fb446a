"""MAVLink 2 signing helpers shared by the onboard link and the simulated autopilot.

pymavlink 2.4.50's ``MAVLink.check_signature`` records a stream's timestamp BEFORE it checks
the signature: one forged packet with a future timestamp makes every later genuine packet of
that (link id, system, component) stream look like a replay, a denial of service.
:class:`SigningMAVLink` verifies the signature first, so only authentic packets move the
replay window.
"""
from __future__ import annotations

import hashlib
import time

from pymavlink.dialects.v20 import common as mavlink2

SIGNING_EPOCH_UNIX_S = 1420070400  # signing timestamps: 10 µs units since 2015-01-01 UTC


def signing_timestamp_now() -> int:
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 100_000)


class SigningMAVLink(mavlink2.MAVLink):
    def check_signature(self, msgbuf, srcSystem, srcComponent) -> bool:
        h = hashlib.new("sha256")
        h.update(self.signing.secret_key)
        h.update(msgbuf[:-6])
        if h.digest()[:6] != bytes(msgbuf[-6:]):
            return False
        return super().check_signature(msgbuf, srcSystem, srcComponent)
