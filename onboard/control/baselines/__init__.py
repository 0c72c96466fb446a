"""Baseline controllers of the paper's comparison: cascade geometric PID (Lee et al. 2010) and
body-rate LQR (Faessler et al. 2017). Both implement :class:`onboard.control.base.Controller`."""
from onboard.control.baselines.common import PositionGains
from onboard.control.baselines.lee_pid import LeeAttitudeGains, LeePidController
from onboard.control.baselines.lqr import BodyRateLqrController, LqrGains, RateLqrGain, body_rate_lqr_gain

__all__ = ["BodyRateLqrController", "LeeAttitudeGains", "LeePidController", "LqrGains", "PositionGains", "RateLqrGain",
           "body_rate_lqr_gain"]
