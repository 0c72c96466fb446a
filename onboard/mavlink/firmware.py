"""Which autopilot firmware is on the other end, its parameters, and whether it would honour the
service's offboard mode. Used by ``ringrotor-onboard check`` and at ``run`` start.

- :func:`probe`: AUTOPILOT_VERSION (MAV_CMD_REQUEST_MESSAGE 148) and the parameters that decide
  offboard behaviour, read with PARAM_REQUEST_READ (:class:`ParamClient`).
- :func:`offboard_verdict`: the refusals (the autopilot would ignore or misread the mode's
  messages), each naming the parameter or firmware to change, and notes.

Parameter encoding: PX4 sends integer parameters bytewise (the int32's bytes in the float field,
capability PARAM_ENCODE_BYTEWISE), ArduPilot as a float cast (PARAM_ENCODE_C_CAST).
The matrix firmware × offboard mode × what to set is in docs/operations.md.
"""
from __future__ import annotations

import math
import struct
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from onboard.errors import LinkError, LinkTimeout, RingRotorError

PX4_PARAMS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "EKF2_EV_DELAY")
PX4_113_PARAMS = ("EKF2_AID_MASK", "EKF2_HGT_MODE")           # PX4 <= 1.13
PX4_114_PARAMS = ("EKF2_EV_CTRL", "EKF2_HGT_REF")             # PX4 >= 1.14
ARDUPILOT_PARAMS = ("GUID_OPTIONS", "GUID_TIMEOUT", "EK3_SRC1_POSXY", "EK3_SRC1_VELXY", "EK3_SRC1_POSZ",
                    "EK3_SRC1_VELZ", "EK3_SRC1_YAW", "VISO_TYPE")
GUID_OPTIONS_THRUST_AS_THRUST = 8                             # bit 3
_REAL_TYPES = (mavlink2.MAV_PARAM_TYPE_REAL32, mavlink2.MAV_PARAM_TYPE_REAL64)


class AutopilotRefused(RingRotorError):
    """The autopilot would ignore or misread the configured offboard mode."""


def int_to_bytewise(value: int) -> float:
    """PX4's encoding of an integer parameter: its int32 bytes read as a float32."""
    return struct.unpack("<f", struct.pack("<i", int(value)))[0]


def bytewise_to_int(value: float) -> int:
    return struct.unpack("<i", struct.pack("<f", value))[0]


def _text(raw) -> str:
    text = raw.decode(errors="replace") if isinstance(raw, bytes) else str(raw)
    return text.split("\x00", 1)[0]


@dataclass(frozen=True)
class AutopilotInfo:
    firmware: str                                 # "px4", "ardupilot" or "unknown"
    version: tuple[int, int, int] | None
    capabilities: int = 0
    params: dict[str, float] = field(default_factory=dict)
    missing: tuple[str, ...] = ()                 # parameters that did not answer

    @property
    def name(self) -> str:
        label = {"px4": "PX4", "ardupilot": "ArduPilot"}.get(self.firmware, "unknown autopilot")
        return label + (" " + ".".join(map(str, self.version)) if self.version else " (no AUTOPILOT_VERSION)")

    def summary(self) -> str:
        shown = ", ".join(f"{k} {v:g}" for k, v in self.params.items())
        return self.name + (f": {shown}" if shown else "") + \
            (f"; no answer for {', '.join(self.missing)}" if self.missing else "")


class ParamClient:
    """PARAM_REQUEST_READ / PARAM_SET over a :class:`onboard.mavlink.link.MavlinkLink`."""

    def __init__(self, link, bytewise: bool):
        self.link = link
        self.bytewise = bytewise
        self._values: dict[str, tuple[float, int]] = {}
        self._cond = threading.Condition()
        link.add_listener("PARAM_VALUE", self._on_param_value)

    def _on_param_value(self, msg, _now: float) -> None:
        if msg.get_srcComponent() != self.link.config.target_component:
            return
        with self._cond:
            self._values[_text(msg.param_id)] = (msg.param_value, msg.param_type)
            self._cond.notify_all()

    def decode(self, wire_value: float, wire_type: int) -> float:
        if wire_type in _REAL_TYPES:
            return float(wire_value)
        return float(bytewise_to_int(wire_value)) if self.bytewise else float(int(wire_value))

    def _wait(self, name: str, send, timeout_s: float, retry_s: float = 0.3) -> tuple[float, int]:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._values.pop(name, None)
        while True:
            send()
            with self._cond:
                self._cond.wait_for(lambda: name in self._values,
                                    min(retry_s, max(0.0, deadline - time.monotonic())))
                if name in self._values:
                    return self._values[name]
            if time.monotonic() >= deadline:
                raise LinkTimeout(f"no PARAM_VALUE for {name} within {timeout_s:.1f} s")

    def read(self, name: str, timeout_s: float = 1.0) -> float:
        cfg = self.link.config
        enc = self.link.encoder()
        value, ptype = self._wait(name, lambda: self.link.send(enc.param_request_read_encode(
            cfg.target_system, cfg.target_component, name.encode(), -1)), timeout_s)
        return self.decode(value, ptype)

    def set(self, name: str, value: float, param_type: int, timeout_s: float = 1.0) -> float:
        """Set and return the value the autopilot reports back (unchanged when it refused)."""
        cfg = self.link.config
        enc = self.link.encoder()
        wire = float(value) if param_type in _REAL_TYPES else (
            int_to_bytewise(int(value)) if self.bytewise else float(int(value)))
        got, ptype = self._wait(name, lambda: self.link.send(enc.param_set_encode(
            cfg.target_system, cfg.target_component, name.encode(), wire, param_type)), timeout_s)
        return self.decode(got, ptype)


def request_version(link, timeout_s: float) -> tuple[int, int] | None:
    """(capabilities, flight_sw_version) from AUTOPILOT_VERSION, or None."""
    got: list = []
    event = threading.Event()

    def on_version(msg, _now):
        got.append((msg.capabilities, msg.flight_sw_version))
        event.set()

    link.add_listener("AUTOPILOT_VERSION", on_version)
    deadline = time.monotonic() + timeout_s
    while not event.is_set() and time.monotonic() < deadline:
        try:
            link.command_long(mavlink2.MAV_CMD_REQUEST_MESSAGE, (mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,),
                              timeout_s=max(0.1, min(1.0, deadline - time.monotonic())))
        except LinkError:
            pass
        event.wait(max(0.0, min(0.3, deadline - time.monotonic())))
    return got[0] if got else None


def probe(link, timeout_s: float = 3.0) -> AutopilotInfo:
    """Version and offboard parameters of a connected autopilot (``link.wait_connected`` first)."""
    t0 = time.monotonic()
    kind = {mavlink2.MAV_AUTOPILOT_PX4: "px4", mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot"}.get(
        link.autopilot_status().autopilot_type, "unknown")
    answer = request_version(link, timeout_s / 2)
    caps, version = 0, None
    if answer is not None:
        caps, sw = answer
        version = (sw >> 24 & 0xFF, sw >> 16 & 0xFF, sw >> 8 & 0xFF)
    if kind == "px4":
        names = PX4_PARAMS + (PX4_113_PARAMS if version is not None and version < (1, 14, 0) else PX4_114_PARAMS)
    elif kind == "ardupilot":
        names = ARDUPILOT_PARAMS
    else:
        names = ()
    bytewise = bool(caps & mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) if caps else kind == "px4"
    client = ParamClient(link, bytewise)
    params, missing = {}, []
    for name in names:
        remaining = timeout_s - (time.monotonic() - t0)
        try:
            params[name] = client.read(name, max(0.2, min(1.0, remaining)))
        except LinkTimeout:
            missing.append(name)
    return AutopilotInfo(kind, version, caps, params, tuple(missing))


def offboard_verdict(info: AutopilotInfo, offboard_mode: str, px4_mixer: str = "airframe") \
        -> tuple[list[str], list[str]]:
    """(refusals, notes) for flying ``offboard_mode`` ("motors" or "rates") on this autopilot."""
    refusals, notes = [], []
    p = info.params
    if info.firmware == "unknown" or info.version is None:
        refusals.append(f"{info.name}: cannot tell whether it honours offboard_mode {offboard_mode!r} "
                        "(no AUTOPILOT_VERSION from a PX4 or ArduPilot autopilot)")
        return refusals, notes
    if info.firmware == "px4":
        if offboard_mode == "motors" and info.version >= (1, 14, 0):
            refusals.append(f"{info.name} ignores SET_ACTUATOR_CONTROL_TARGET (removed in PX4 1.14): set "
                            "mavlink.offboard_mode = \"rates\", or fly PX4 <= 1.13 with the pass-through mixer")
        elif offboard_mode == "motors" and px4_mixer != "passthrough":
            refusals.append(f"{info.name} mixes SET_ACTUATOR_CONTROL_TARGET group 0 as roll/pitch/yaw/thrust: "
                            "load the pass-through mixer (docs/operations.md) and set "
                            "mavlink.px4_mixer = \"passthrough\", or use offboard_mode = \"rates\"")
        elif offboard_mode == "motors":
            notes.append("pass-through mixer declared in mavlink.px4_mixer (not readable over MAVLink)")
        loss = p.get("COM_OF_LOSS_T")
        if loss is not None:
            notes.append(f"offboard loss after COM_OF_LOSS_T {loss:g} s, then COM_OBL_RC_ACT "
                         f"{p.get('COM_OBL_RC_ACT', math.nan):g}")
        if p.get("COM_RC_IN_MODE", 4) != 4:
            notes.append(f"COM_RC_IN_MODE {p['COM_RC_IN_MODE']:g}: set 4 to fly without RC")
    elif info.firmware == "ardupilot":
        if offboard_mode == "motors":
            refusals.append(f"{info.name} has no MAVLink motor-command stream (SET_ACTUATOR_CONTROL_TARGET "
                            "is ignored): set mavlink.offboard_mode = \"rates\" (GUIDED_NOGPS)")
        opts = p.get("GUID_OPTIONS")
        if offboard_mode == "rates" and opts is None:
            refusals.append(f"{info.name}: GUID_OPTIONS did not answer: cannot tell whether "
                            "SET_ATTITUDE_TARGET thrust is read as thrust")
        elif offboard_mode == "rates" and not int(opts) & GUID_OPTIONS_THRUST_AS_THRUST:
            refusals.append(f"{info.name} reads SET_ATTITUDE_TARGET thrust as a climb rate: set GUID_OPTIONS "
                            f"bit 3 (GUID_OPTIONS = {int(opts) | GUID_OPTIONS_THRUST_AS_THRUST})")
        if "GUID_TIMEOUT" in p:
            notes.append(f"target loss after GUID_TIMEOUT {p['GUID_TIMEOUT']:g} s (then level, zero climb)")
    if info.missing:
        notes.append(f"no answer for {', '.join(info.missing)}")
    return refusals, notes


def ensure_offboard_supported(link, offboard_mode: str, px4_mixer: str, timeout_s: float = 3.0) -> AutopilotInfo:
    """:func:`probe` + :func:`offboard_verdict`; :class:`AutopilotRefused` naming what to change."""
    info = probe(link, timeout_s)
    refusals, _ = offboard_verdict(info, offboard_mode, px4_mixer)
    if refusals:
        raise AutopilotRefused(f"refusing offboard_mode {offboard_mode!r}: " + "; ".join(refusals))
    return info
