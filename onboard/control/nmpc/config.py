"""Typed NMPC configuration (defaults: Table II of the paper), loadable from a TOML section.

Example TOML::

    [nmpc]
    horizon_steps = 20
    dt_s = 0.05
    weight_pos = [200.0, 200.0, 200.0]
    terminal_weight_scale = 1.0
    max_degraded_steps = 3
    disturbance_observer = true
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import msgspec

from onboard.errors import ConfigError
from onboard.interface.missionfile import read_toml

Vec3 = tuple[float, float, float]
Vec4 = tuple[float, float, float, float]
QP_MODES = ("speed_abs", "speed", "balance", "robust")


def default_cache_dir() -> Path:
    """$RINGROTOR_CACHE_DIR/nmpc if set, else ~/.cache/ringrotor/nmpc."""
    env = os.environ.get("RINGROTOR_CACHE_DIR")
    return Path(env) / "nmpc" if env else Path.home() / ".cache" / "ringrotor" / "nmpc"


@dataclass(frozen=True)
class NmpcConfig:
    """NMPC problem and solver settings. Weights are diagonal entries (unitless)."""

    horizon_steps: int = 20                 # N
    dt_s: float = 0.05                      # shooting interval
    control_period_s: float = 0.01          # how often step() is called (warm-start shift)
    weight_pos: Vec3 = (200.0, 200.0, 200.0)
    weight_vel: Vec3 = (1.0, 1.0, 1.0)
    weight_att: Vec3 = (100.0, 100.0, 100.0)    # on vec(conj(q_ref) ⊗ q)
    weight_rate: Vec3 = (1.0, 1.0, 1.0)
    weight_thrust: Vec4 = (1.0, 1.0, 1.0, 1.0)  # on u - u_ref
    terminal_weight_scale: float = 1.0      # Q_N = scale * diag(Q_p, Q_v, Q_q, Q_ω)
    thrust_min_n: float = 0.0
    thrust_max_n: float = 6.5
    hessian_reg: float = 1e-6               # added to the Gauss-Newton Hessian diagonal
    max_degraded_steps: int = 3             # shifted-solution steps before FAILED
    qp_mode: Literal["speed_abs", "speed", "balance", "robust"] = "speed_abs"
    qp_iter_max: int = 30
    cache_dir: str | None = None            # None: default_cache_dir()
    opt_flags: tuple[str, ...] = ("-O3",)   # gcc optimisation flags (part of the cache key)
    # Offset-free option (disturbance.py): estimate f_ext / tau_ext, correct the targets.
    disturbance_observer: bool = True
    dob_force_time_constant_s: float = 0.2
    dob_torque_time_constant_s: float = 0.2
    dob_max_force_n: float = 5.0
    dob_max_torque_nm: float = 0.8          # a rotor losing 30 % of 6.5 N at a 0.2 m arm is ~0.4 N·m

    def __post_init__(self):
        def need(cond: bool, field: str, what: str):
            if not cond:
                raise ConfigError(f"nmpc.{field}: {what}, got {getattr(self, field)!r}")

        need(isinstance(self.horizon_steps, int) and self.horizon_steps >= 1, "horizon_steps", "must be an integer >= 1")
        for name in ("dt_s", "control_period_s"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be > 0")
        need(self.control_period_s <= self.dt_s, "control_period_s", "must not exceed dt_s")
        for name in ("weight_pos", "weight_vel", "weight_att", "weight_rate", "weight_thrust"):
            need(all(math.isfinite(w) and w >= 0 for w in getattr(self, name)), name, "weights must be >= 0")
        need(self.terminal_weight_scale >= 0, "terminal_weight_scale", "must be >= 0")
        need(0 <= self.thrust_min_n < self.thrust_max_n, "thrust_max_n", "must exceed thrust_min_n >= 0")
        need(self.hessian_reg > 0, "hessian_reg", "must be > 0 (the GN Hessian is only PSD)")
        need(isinstance(self.max_degraded_steps, int) and self.max_degraded_steps >= 0,
             "max_degraded_steps", "must be an integer >= 0")
        need(self.qp_mode in QP_MODES, "qp_mode", f"must be one of {QP_MODES}")
        for name in ("dob_force_time_constant_s", "dob_torque_time_constant_s", "dob_max_force_n", "dob_max_torque_nm"):
            need(math.isfinite(getattr(self, name)) and getattr(self, name) > 0, name, "must be > 0")
        need(isinstance(self.qp_iter_max, int) and self.qp_iter_max >= 1, "qp_iter_max", "must be >= 1")

    @property
    def cache_path(self) -> Path:
        return Path(self.cache_dir).expanduser() if self.cache_dir else default_cache_dir()

    def replace(self, **changes) -> "NmpcConfig":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, raw: dict, source: str = "<dict>") -> "NmpcConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown nmpc field(s) {unknown}")
        try:
            return msgspec.convert(raw, cls)
        except msgspec.ValidationError as exc:
            raise ConfigError(f"{source}: nmpc: {exc}") from exc

    @classmethod
    def from_toml(cls, path: str | Path, section: str = "nmpc") -> "NmpcConfig":
        """Load the ``[section]`` table of a TOML file (missing keys take the defaults)."""
        path = Path(path)
        raw = read_toml(path)  # ConfigError naming the file when unreadable or not TOML
        table = raw.get(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{section}] must be a table")
        return cls.from_dict(table, source=f"{path} [{section}]")
