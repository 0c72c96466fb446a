"""Whether the simulated autopilot's estimator takes vision: its firmware profile's real
parameters, read by :meth:`sim.autopilot.firmware.FirmwareRules.vision_aiding` (the delay by
``ev_delay_s``), as the firmware reads them.

- PX4 ≤ 1.13: EKF2_AID_MASK bit 3 (8, vision position); the default (1, GPS) does not fuse vision.
- PX4 ≥ 1.14: EKF2_EV_CTRL bit 0 (1, horizontal position); the default (15) does.
- ArduPilot: VISO_TYPE = 1 (MAVLink) and EK3_SRC1_POSXY = 6 (ExternalNav); defaults 0 and 3 do not.
- Vision height only with EKF2_HGT_MODE/EKF2_HGT_REF = 3 or EK3_SRC1_POSZ = 6 (else the barometer).

:data:`VISION_PARAMS` are the values to set per profile (docs/mocap.md); the HIL rig boots the sim
with them when the service forwards mocap.
"""
from __future__ import annotations

VISION_PARAMS: dict[str, dict[str, float]] = {
    "px4-1.13": {"EKF2_AID_MASK": 24, "EKF2_HGT_MODE": 3},
    "px4-1.15": {"EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3},
    "ardupilot-4.5": {"VISO_TYPE": 1, "EK3_SRC1_POSXY": 6, "EK3_SRC1_POSZ": 6, "EK3_SRC1_YAW": 6,
                      "EK3_SRC1_VELXY": 0, "EK3_SRC1_VELZ": 0},
}


def vision_params(profile: str) -> dict[str, float]:
    return dict(VISION_PARAMS.get(profile, {}))


def vision_off_reason(fw) -> str:
    """Why the firmware's parameters keep vision position out of its estimator ("" if they do not),
    from :meth:`sim.autopilot.firmware.FirmwareRules.vision_aiding`."""
    if fw.vision_aiding()["pos_xy"]:
        return ""
    if fw.ardupilot:
        return "VISO_TYPE must be 1 and EK3_SRC1_POSXY 6 (ExternalNav)"
    if "EKF2_AID_MASK" in fw.params:
        return "EKF2_AID_MASK bit 3 (vision position) is not set"
    return "EKF2_EV_CTRL bit 0 (horizontal position) is not set"
