"""Time-constant estimate of a first-order approach from sampled sizes."""
from __future__ import annotations

import numpy as np


def tail_time_constant_s(t_s, size_m, target_m: float, err_hi_m: float, err_lo_m: float = 0.001) -> float:
    """Least-squares slope of ln|L - L_ref| over the samples with err_lo <= |e| <= err_hi
    (the linear, unsaturated part of the approach): returns tau = -1/slope."""
    t = np.asarray(t_s, float)
    e = np.abs(np.asarray(size_m, float) - target_m)
    sel = (e >= err_lo_m) & (e <= err_hi_m)
    if sel.sum() < 5:
        raise AssertionError(f"only {sel.sum()} samples in the fit window")
    slope = np.polyfit(t[sel], np.log(e[sel]), 1)[0]
    return -1.0 / slope
