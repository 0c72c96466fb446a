"""Whether the simulated autopilot's estimator takes vision, and with what delay: its firmware
profile's real parameters (sim/autopilot/profiles.py), as the firmware reads them.

- PX4 ≤ 1.13: EKF2_AID_MASK bit 3 (8, vision position); the default (1, GPS) does not fuse vision.
- PX4 ≥ 1.14: EKF2_EV_CTRL bit 0 (1, horizontal position); the default (15) does.
- ArduPilot: VISO_TYPE = 1 (MAVLink) and EK3_SRC1_POSXY = 6 (ExternalNav); defaults 0 and 3 do not.
- The delay: EKF2_EV_DELAY (PX4) or VISO_DELAY_MS (ArduPilot), milliseconds.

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


def vision_fusion(params) -> tuple[bool, str, float | None]:
    """(fused?, why not, delay in s from the parameters or None) for a ParamStore."""
    if "EKF2_AID_MASK" in params:
        on = bool(params.get_int("EKF2_AID_MASK") & 8)
        why = "" if on else "EKF2_AID_MASK bit 3 (vision position) is not set"
    elif "EKF2_EV_CTRL" in params:
        on = bool(params.get_int("EKF2_EV_CTRL") & 1)
        why = "" if on else "EKF2_EV_CTRL bit 0 (horizontal position) is not set"
    elif "VISO_TYPE" in params:
        on = params.get_int("VISO_TYPE") == 1 and params.get_int("EK3_SRC1_POSXY") == 6
        why = "" if on else "VISO_TYPE must be 1 and EK3_SRC1_POSXY 6 (ExternalNav)"
    else:
        return True, "", None
    delay = "EKF2_EV_DELAY" if "EKF2_EV_DELAY" in params else "VISO_DELAY_MS" if "VISO_DELAY_MS" in params else None
    return on, why, (params.get(delay) / 1000.0 if delay else None)
