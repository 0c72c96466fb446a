"""``[mocap]`` of the sim vehicle config: the simulated motion-capture system.

The pose is served over the Qualisys Track Manager real-time protocol (``protocol = "qtm"``: TCP,
little endian, as QTM 2.x serves it to ``qtm-rt``) or OptiTrack's NatNet (``protocol = "natnet"``:
UDP unicast, as Motive serves it to NatNet clients such as ``natnet``). Rate, latency and noise default to a typical Qualisys room
(Arqus/Miqus cameras at 100-300 Hz, 6-7 ms end to end, sub-millimetre noise); a realism profile
can set them.
"""
from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec

Pos = Annotated[float, msgspec.Meta(gt=0)]
NonNeg = Annotated[float, msgspec.Meta(ge=0)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]
Quat = Annotated[list[float], msgspec.Meta(min_length=4, max_length=4)]


class MocapServerCfg(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    enabled: bool = True
    protocol: Literal["qtm", "natnet"] = "qtm"   # Qualisys QTM RT (sim/mocap/qtm_server.py) | NatNet (natnet_server.py)
    bind_host: str = "127.0.0.1"
    # 0: ephemeral (status file). QTM RT: the TCP port (QTM's own is 22223); NatNet: the UDP
    # command port (Motive's is 1510; unicast frames go to the client's command socket)
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 0
    natnet_version: Literal["3.0", "3.1", "4.0", "4.1"] = "4.1"   # NatNet bitstream (Motive 2.x: 3.x, 3.0: 4.0, 3.1+: 4.1)
    body_name: str = "ringrotor"
    rate_hz: Annotated[float, msgspec.Meta(ge=1, le=1000)] = 100.0   # capture rate
    latency_s: Annotated[float, msgspec.Meta(ge=0, le=0.5)] = 0.006  # capture → frame on the wire
    pos_noise_m: NonNeg = 0.0002
    att_noise_rad: NonNeg = math.radians(0.05)
    # The lab frame the cameras were calibrated in, relative to the sim's ENU world (the onboard
    # [mocap] alignment must describe the same): rotation lab → ENU, lab origin in ENU.
    lab_to_enu_wxyz: Quat = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    lab_origin_enu_m: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    # The rigid body's local frame relative to the vehicle's FLU body frame.
    flu_to_body_wxyz: Quat = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    max_clients: Annotated[int, msgspec.Meta(ge=1, le=16)] = 4
