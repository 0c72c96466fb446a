"""Per-stage NMPC parameters along the horizon (the paper's future work 2).

- ``"morph_aware"``: the size L(t) over the horizon is predicted from the planned profile
  L_ref(t) and the measured size with the servo's first-order model dL/dt = (L_ref − L)/σ
  (optionally rate-limited), and every stage gets the model's parameters at its predicted size.
- ``"frozen"``: the current stage parameters repeated over the whole horizon (as in the paper).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from onboard.errors import ConfigError
from onboard.model import Payload, VehicleModel
from onboard.model import layout
from onboard.servo.model import SERVO_MODEL

Mode = Literal["morph_aware", "frozen"]
MODES = ("morph_aware", "frozen")


@dataclass(eq=False)
class StageParamProvider:
    """Fills the (N+1, N_PARAMS) stage parameters the NMPC consumes."""

    vehicle: VehicleModel
    horizon_steps: int = 20
    dt_s: float = 0.05
    mode: Mode = "morph_aware"
    servo_sigma_s: float = SERVO_MODEL.sigma_s
    servo_max_rate_m_s: float | None = None      # None: no rate limit
    payload: Payload | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"stage parameter mode must be one of {MODES}, got {self.mode!r}")
        if not self.servo_sigma_s > 0:
            raise ConfigError(f"servo_sigma_s must be > 0 s, got {self.servo_sigma_s!r}")
        if self.servo_max_rate_m_s is not None and not self.servo_max_rate_m_s > 0:
            raise ConfigError(f"servo_max_rate_m_s must be > 0 m/s or None, got {self.servo_max_rate_m_s!r}")
        self._decay = math.exp(-self.dt_s / self.servo_sigma_s)
        self.set_payload(self.payload)

    def set_payload(self, payload: Payload | None) -> None:
        """A grasped (or released) object: mass and inertia change at once on every stage."""
        self.payload = payload
        self._coeffs = self.vehicle.param_polynomial(payload)

    def predict_sizes(self, size_now_m: float, size_ref_m: np.ndarray | None) -> np.ndarray:
        """(N+1,) predicted sizes; row k is k·dt ahead. L_ref is held over each interval."""
        n = self.horizon_steps
        sizes = np.empty(n + 1)
        sizes[0] = size_now_m
        if self.mode == "frozen" or size_ref_m is None:
            sizes[1:] = size_now_m
            return sizes
        ref = np.asarray(size_ref_m, dtype=float)
        if ref.shape != (n + 1,):
            raise ConfigError(f"size profile must have {n + 1} samples, got shape {ref.shape}")
        if self.servo_max_rate_m_s is None:
            for k in range(1, n + 1):   # exact solution of the linear ODE with L_ref held
                sizes[k] = ref[k - 1] + (sizes[k - 1] - ref[k - 1]) * self._decay
            return sizes
        # Exact solution of dL/dt = clip((L_ref - L) / sigma, ±vmax) with L_ref held per stage:
        # at the rate limit while |L_ref - L| > vmax sigma, then the exponential approach.
        dt, sigma, vmax = self.dt_s, self.servo_sigma_s, self.servo_max_rate_m_s
        band = vmax * sigma
        size = float(size_now_m)
        refs = ref.tolist()
        for k in range(1, n + 1):
            r = refs[k - 1]
            e = size - r
            mag = abs(e)
            if mag > band:
                t_sat = (mag - band) / vmax
                if t_sat >= dt:
                    size -= math.copysign(vmax * dt, e)
                    sizes[k] = size
                    continue
                e = math.copysign(band, e) * math.exp(-(dt - t_sat) / sigma)
            else:
                e *= self._decay
            size = r + e
            sizes[k] = size
        return sizes

    def stage_params(self, size_now_m: float, size_ref_m: np.ndarray | None = None,
                     f_ext_enu_n=None) -> np.ndarray:
        """(N+1, N_PARAMS) from the measured size and (morph-aware) the planned profile."""
        size_now = float(np.clip(size_now_m, self.vehicle.size_min_m, self.vehicle.size_max_m))
        sizes = self.predict_sizes(size_now, size_ref_m)
        params = self.vehicle.stage_vectors(sizes, coeffs=self._coeffs)
        if f_ext_enu_n is not None:
            params[:, layout.SL_F_EXT] = np.asarray(f_ext_enu_n, dtype=float)
        return params
