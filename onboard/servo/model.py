"""The size servo's response, as the onboard side models it: ONE home for these numbers.

First order with a rate limit (the paper's eq. 13, the firmware's P law):
``dL/dt = clip((L_ref − L) / sigma_s, ±max_rate_m_s)``.

Read by everything under ``onboard/``: the NMPC's size prediction along the horizon
(``onboard/control/nmpc/stage_params.py``), the mission planner and the grasp's contact detector
(``onboard/missions/planning.py`` ServoPlanModel), the service config's defaults
(``[control].servo_sigma_s`` / ``servo_max_rate_m_s``) and the servo protocol's default
:class:`~onboard.servo.protocol.BoardConfig`. The firmware's compiled-in defaults
(``firmware_servo/core/board_config.h``: ``SC_DEFAULT_SIGMA_MS``, ``SC_DEFAULT_RATE_MAX_UM_S``)
are C and cannot import this; ``tests/servo/test_servo_model_source.py`` parses the header and
fails when they differ.

The simulator's TRUE servo (sim/plant.py, sim/servo_board/mechanics.py) has its own numbers in
its own profile and never imports this module: the sim is the judge, not a copy of our model.
"""
from __future__ import annotations

import msgspec


class ServoModel(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The servo's first-order response (SI)."""

    sigma_s: float = 0.150          # P-law time constant (board_config.h SC_DEFAULT_SIGMA_MS)
    max_rate_m_s: float = 0.0806    # DS3230 8.06 rad/s × 40 mm turntable / 4 gaps (SC_DEFAULT_RATE_MAX_UM_S)

    @property
    def sigma_ms(self) -> int:
        return round(self.sigma_s * 1e3)

    @property
    def max_rate_um_s(self) -> int:
        return round(self.max_rate_m_s * 1e6)


SERVO_MODEL = ServoModel()
