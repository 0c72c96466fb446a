"""Build a controller by name ("nmpc", "pid", "lqr") for the service, the demo and the benches."""
from __future__ import annotations

from onboard.errors import ConfigError
from onboard.model import VehicleModel

CONTROLLERS = ("nmpc", "pid", "lqr")


def make_controller(name: str, model: VehicleModel, *, nmpc_config=None, cache_dir=None, progress=None,
                    control_period_s: float = 0.01, as_fallback: bool = False):
    """``as_fallback``: a baseline with integral action on the position loop (Table II has none), so
    that taking over from the NMPC in flight leaves no steady error from unmodelled mass."""
    gains = None
    if as_fallback and name in ("pid", "lqr"):
        from onboard.control.baselines.common import PositionGains

        gains = PositionGains.fallback()
    if name == "nmpc":
        from onboard.control.nmpc.config import NmpcConfig
        from onboard.control.nmpc.controller import NmpcController

        cfg = nmpc_config or NmpcConfig(control_period_s=control_period_s)
        return NmpcController(cfg, model, cache_dir=cache_dir, progress=progress)
    if name == "pid":
        from onboard.control.baselines.lee_pid import LeePidController

        return LeePidController(model, position_gains=gains)
    if name == "lqr":
        from onboard.control.baselines.lqr import BodyRateLqrController

        return BodyRateLqrController(model, position_gains=gains, control_period_s=control_period_s)
    raise ConfigError(f"unknown controller {name!r}; choose one of {', '.join(CONTROLLERS)}")
