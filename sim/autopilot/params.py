"""The parameter protocol of the simulated autopilot: PARAM_REQUEST_LIST / PARAM_REQUEST_READ /
PARAM_SET answered with PARAM_VALUE, over the profile's parameters (:mod:`sim.autopilot.profiles`).

Encoding of integer parameters in the float ``param_value`` field:
- PX4 (capability PARAM_ENCODE_BYTEWISE): the int32's four bytes are the float's bytes;
- ArduPilot (PARAM_ENCODE_C_CAST): the integer converted to float.
A PARAM_SET whose type does not match the parameter's, an unknown name or a value outside the
parameter's range changes nothing; the autopilot answers with the current value (as PX4 and
ArduPilot do, so the sender sees its set did not take). Values live in :class:`ParamStore`;
the flight logic reads them each step, so a change acts at once.
"""
from __future__ import annotations

import logging
import math

from onboard.errors import ConfigError
from onboard.mavlink.firmware import bytewise_to_int, int_to_bytewise
from sim.autopilot.profiles import REAL32, Profile

log = logging.getLogger(__name__)


def _param_id(raw) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


class ParamStore:
    """Current values of one profile's parameters (names checked, values typed and in range)."""

    def __init__(self, profile: Profile, boot_values: dict[str, float] | None = None, source: str = "params"):
        self.profile = profile
        self._defs = {p.name: p for p in profile.params}
        self._index = {p.name: i for i, p in enumerate(profile.params)}
        self._values = {p.name: float(p.default) for p in profile.params}
        self.sets_accepted = 0
        self.sets_refused = 0
        for name, value in (boot_values or {}).items():
            if name not in self._defs:
                raise ConfigError(f"{source}: {profile.name} has no parameter {name!r} "
                                  f"(known: {', '.join(sorted(self._defs))})")
            try:
                self._values[name] = self._coerce(name, value)
            except ValueError as exc:
                raise ConfigError(f"{source}.{name}: {exc}") from None

    def _coerce(self, name: str, value: float) -> float:
        d = self._defs[name]
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{value!r} is not finite")
        if d.type != REAL32:
            if value != int(value):
                raise ValueError(f"{value!r} is not an integer ({name} is an integer parameter)")
        if not d.lo <= value <= d.hi:
            raise ValueError(f"{value!r} outside [{d.lo:g}, {d.hi:g}]")
        return value

    def __contains__(self, name: str) -> bool:
        return name in self._defs

    def get(self, name: str) -> float:
        return self._values[name]

    def get_int(self, name: str) -> int:
        return int(self._values[name])

    def set(self, name: str, value: float) -> float:
        """Set a parameter (ValueError when out of range or of the wrong kind); returns the value."""
        self._values[name] = self._coerce(name, value)
        return self._values[name]

    def items(self):
        return ((p.name, self._values[p.name]) for p in self.profile.params)

    # ------------------------------------------------------------------ wire
    def wire_value(self, name: str) -> float:
        d = self._defs[name]
        value = self._values[name]
        if d.type != REAL32 and self.profile.bytewise_params:
            return int_to_bytewise(int(value))
        return value

    def from_wire(self, name: str, wire_value: float, wire_type: int) -> float:
        d = self._defs[name]
        if wire_type != d.type:
            raise ValueError(f"type {wire_type} does not match {name}'s type {d.type}")
        if d.type != REAL32 and self.profile.bytewise_params:
            return float(bytewise_to_int(wire_value))
        return float(wire_value)

    def param_value_msg(self, enc, name: str):
        d = self._defs[name]
        return enc.param_value_encode(name.encode(), self.wire_value(name), d.type, len(self._defs), self._index[name])

    def handle(self, enc, msg) -> tuple[list, bool]:
        """(PARAM_VALUE replies, broadcast?) for one PARAM_* message; ([], False) for others.
        Replies to a read go to the sender; the value after a set goes to every link."""
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            return [self.param_value_msg(enc, p.name) for p in self.profile.params], False
        if mtype == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index < len(self.profile.params):
                    return [self.param_value_msg(enc, self.profile.params[msg.param_index].name)], False
                return [], False
            name = _param_id(msg.param_id)
            return ([self.param_value_msg(enc, name)] if name in self._defs else []), False
        if mtype == "PARAM_SET":
            name = _param_id(msg.param_id)
            if name not in self._defs:
                self.sets_refused += 1
                log.info("PARAM_SET of unknown parameter %r ignored", name)
                return [], False
            try:
                old = self._values[name]
                new = self.set(name, self.from_wire(name, msg.param_value, msg.param_type))
                self.sets_accepted += 1
                if new != old:
                    log.info("parameter %s: %g -> %g", name, old, new)
            except ValueError as exc:
                self.sets_refused += 1
                log.info("PARAM_SET %s refused: %s", name, exc)
            return [self.param_value_msg(enc, name)], True
        return [], False


PARAM_MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
