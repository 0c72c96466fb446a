"""Build a controller by name ("nmpc", "pid", "lqr") for the service, the demo and the benches."""
from __future__ import annotations

from onboard.errors import ConfigError
from onboard.model import VehicleModel

CONTROLLERS = ("nmpc", "pid", "lqr")


def make_controller(name: str, model: VehicleModel, *, nmpc_config=None, cache_dir=None, progress=None,
                    control_period_s: float = 0.01, as_fallback: bool = False):
    """``as_fallback``: a baseline with integral action on the position loop (Table II has none), so
    that taking over from the NMPC in flight leaves no steady error from unmodelled mass.

    ``control_period_s`` is how often the caller steps the controller. An ``nmpc_config`` with
    another ``control_period_s`` is refused (its warm-start shift would be wrong every step)."""
    if not control_period_s > 0:
        raise ConfigError(f"control_period_s must be > 0, got {control_period_s!r}")
    gains = None
    if as_fallback and name in ("pid", "lqr"):
        from onboard.control.baselines.common import PositionGains

        gains = PositionGains.fallback()
    if name == "nmpc":
        from onboard.control.nmpc.config import NmpcConfig
        from onboard.control.nmpc.controller import NmpcController

        cfg = nmpc_config or NmpcConfig(control_period_s=control_period_s)
        check_control_period(cfg.control_period_s, control_period_s, "the NMPC")
        return NmpcController(cfg, model, cache_dir=cache_dir, progress=progress)
    if name == "pid":
        from onboard.control.baselines.lee_pid import LeePidController

        return LeePidController(model, position_gains=gains)
    if name == "lqr":
        from onboard.control.baselines.lqr import BodyRateLqrController

        return BodyRateLqrController(model, position_gains=gains, control_period_s=control_period_s)
    raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")


def check_control_period(controller_period_s: float, loop_period_s: float, who: str = "the controller") -> None:
    """Refuse a controller built for another period than the one it is stepped at."""
    if abs(controller_period_s - loop_period_s) > 1e-9 * max(1.0, loop_period_s):
        raise ConfigError(f"{who} is built for a {controller_period_s * 1e3:g} ms control period but is "
                          f"stepped every {loop_period_s * 1e3:g} ms: configure one period ([control].rate_hz)")
