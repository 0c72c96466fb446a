"""``[mocap]`` of the onboard service config (typed, validated; units in the names).

Example (config/onboard.example.toml)::

    [mocap]
    enabled = true
    system = "qualisys"          # "qualisys" (qtm-rt) | "natnet" (OptiTrack Motive, the natnet client)
    host = "192.168.1.10"        # the QTM / Motive computer
    port = 22223                 # QTM's little-endian RT port; NatNet: Motive's command port 1510
    body = "ringrotor"           # rigid-body name as defined in QTM / Motive
    rate_hz = 100.0              # streamed rate (QTM's capture rate or a divisor of it)
    lab_to_enu_wxyz = [1, 0, 0, 0]    # rotation taking lab-frame vectors into ENU
    lab_origin_enu_m = [0, 0, 0]      # the lab origin expressed in ENU
    flu_to_body_wxyz = [1, 0, 0, 0]   # rotation taking FLU vectors into the rigid body's frame
"""
from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec

Pos = Annotated[float, msgspec.Meta(gt=0)]
Quat = Annotated[list[float], msgspec.Meta(min_length=4, max_length=4)]
Vec3 = Annotated[list[float], msgspec.Meta(min_length=3, max_length=3)]


class MocapSection(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    enabled: bool = False
    system: Literal["qualisys", "natnet"] = "qualisys"
    host: str = "127.0.0.1"
    port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 0   # 0: the system's own (QTM 22223, NatNet command 1510)
    body: str = "ringrotor"
    # NatNet (system = "natnet"): unicast (Motive's Transmission Type "Unicast") or multicast
    natnet_multicast: bool = False
    natnet_multicast_group: str = "239.255.42.99"   # Motive's default multicast interface
    natnet_data_port: Annotated[int, msgspec.Meta(ge=1, le=65535)] = 1511   # multicast only
    local_host: str = "0.0.0.0"                 # NatNet: this computer's address on the mocap network
    protocol_version: str = "1.25"              # QTM RT protocol version asked for
    component: Literal["6d", "6deuler"] = "6d"  # rotation matrix, or QTM's Euler angles
    rate_hz: Annotated[float, msgspec.Meta(ge=1, le=1000)] = 100.0
    connect_timeout_s: Pos = 5.0                # per attempt; the client retries every reconnect_period_s
    reconnect_period_s: Pos = 1.0
    lab_to_enu_wxyz: Quat = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    lab_origin_enu_m: Vec3 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    flu_to_body_wxyz: Quat = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    # Quality checks (onboard.mocap.monitor)
    lost_after_s: Pos = 0.3                     # no good frame this long: mocap LOST (10 ms at 100 Hz: 30 frames)
    frozen_after_frames: Annotated[int, msgspec.Meta(ge=2)] = 5   # identical poses in a row: frozen
    max_speed_m_s: Pos = 10.0                   # faster than this between frames: a jump
    max_rate_rad_s: Pos = 30.0
    # What goes to the autopilot (ODOMETRY covariance diagonal, 1-sigma)
    forward: bool = True
    pos_std_m: Pos = 0.002
    att_std_rad: Pos = math.radians(0.5)
    timesync_period_s: Pos = 1.0               # TIMESYNC requests to the autopilot
    # Stamps: "capture" = the system's own frame time mapped onto ours (its offset estimated from the
    # least-delayed frames), minus capture_latency_s: the network/scheduling jitter on the way here
    # does not reach the estimator; "arrival" = when the frame arrived (EKF2_EV_DELAY covers the rest).
    stamp: Literal["capture", "arrival"] = "capture"
    capture_latency_s: Annotated[float, msgspec.Meta(ge=0, le=0.2)] = 0.0   # the system's own minimum latency
    # The controller's state: the autopilot's fused estimate (mocap → ODOMETRY → EKF2/EKF3), or a
    # fusion on the onboard computer of the mocap pose with the autopilot's IMU (HIGHRES_IMU).
    state_source: Literal["autopilot", "onboard"] = "autopilot"
    gate_state: bool = True                    # "autopilot": its estimate counts as stale while mocap is lost
    # "onboard": the filter's noise model (onboard.mocap.fusion.FusionTuning; 1-sigma, SI)
    fusion_pos_std_m: Pos = 0.0005             # mocap position noise per axis
    fusion_accel_psd: Pos = 0.5                # IMU acceleration error, (m/s²)²/Hz
    fusion_jerk_psd: Pos = 400.0               # without an IMU stream: white-noise jerk, (m/s³)²/Hz
    # The accelerometer as the filter's input (HIGHRES_IMU asked for at fusion_imu_rate_hz). Off by
    # default: the filter runs on this computer's clock, and a simulator that falls behind real time
    # (HIL on a loaded host) feeds accelerations per sim second (docs/mocap.md)
    fusion_use_accel: bool = False
    fusion_imu_rate_hz: Annotated[float, msgspec.Meta(gt=0, le=1000)] = 100.0

    def fusion_tuning(self):
        from onboard.mocap.fusion import FusionTuning

        return FusionTuning(pos_std_m=self.fusion_pos_std_m, accel_psd=self.fusion_accel_psd,
                            jerk_psd=self.fusion_jerk_psd, use_accel=self.fusion_use_accel)

    @property
    def server_port(self) -> int:
        """The port to connect to: ``port``, or the system's own when it is 0."""
        return self.port or {"qualisys": 22223, "natnet": 1510}[self.system]

    def __post_init__(self):
        for name in ("lab_to_enu_wxyz", "flu_to_body_wxyz"):
            q = getattr(self, name)
            if not all(math.isfinite(v) for v in q) or abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 1e-3:
                raise ValueError(f"mocap.{name} must be a unit quaternion [w, x, y, z], got {q}")
        if not self.body.strip():
            raise ValueError("mocap.body must name the rigid body")
        try:
            major, minor = (int(x) for x in self.protocol_version.split("."))
        except ValueError:
            raise ValueError(f"mocap.protocol_version must be MAJOR.MINOR, got {self.protocol_version!r}") from None
        if (major, minor) < (1, 8):
            raise ValueError("mocap.protocol_version: qtm-rt needs 1.8 or newer")
