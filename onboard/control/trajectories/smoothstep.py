"""Rest-to-rest smoothstep polynomials s(u), u in [0, 1], used for ramps and straight segments.

Degree 5 is the minimum-jerk profile 10u³ − 15u⁴ + 6u⁵ (velocity and acceleration zero at both
ends); degree 7 is the minimum-snap profile 35u⁴ − 84u⁵ + 70u⁶ − 20u⁷ (jerk zero too).
"""
from __future__ import annotations

from functools import lru_cache
from math import comb

import casadi as ca
import numpy as np
from numpy.polynomial import polynomial as P

from onboard.control.kernels import MAX_ROWS, Kernel, clip, kernel, on_warm_up, over_rows


@lru_cache(maxsize=None)
def _coeffs(degree: int) -> np.ndarray:
    """(degree + 2, 6): column d holds the increasing-power coefficients of d^d s/du^d (d = 0..4);
    column 5 those of ∫₀ᵘ s."""
    if degree % 2 == 0 or degree < 3:
        raise ValueError("smoothstep degree must be odd and >= 3")
    k = (degree - 1) // 2
    # s(u) = u^(k+1) * sum_{n=0..k} C(k+n, n) C(2k+1, k-n) (-u)^n  (the classic closed form)
    c = np.zeros(degree + 1)
    for n in range(k + 1):
        c[k + 1 + n] = comb(k + n, n) * comb(2 * k + 1, k - n) * (-1) ** n
    out = np.zeros((degree + 2, 6))
    col = c
    for d in range(5):
        out[: col.shape[0], d] = col
        col = P.polyder(col)
    out[:, 5] = P.polyint(c)
    return out


def _powers(u: np.ndarray, degree: int) -> np.ndarray:
    return np.clip(u, 0.0, 1.0)[..., None] ** np.arange(degree + 2)


def smoothstep_all(u, degree: int = 7) -> np.ndarray:
    """(6, M): s(u), its derivatives 1..4 (0 outside (0, 1)) and ∫₀ᵘ s, for u clipped to [0, 1].

    A CasADi kernel for up to MAX_ROWS samples (onboard/control/kernels.py); the reference form
    is :func:`smoothstep_all_numpy`."""
    u = np.asarray(u, dtype=float)
    if u.ndim != 1 or not 0 < u.shape[0] <= MAX_ROWS:
        return smoothstep_all_numpy(u, degree)
    (out,) = _smoothstep_kernel(degree, u.shape[0])(u)
    return out.T.copy()


def smoothstep_row_function(degree: int) -> ca.Function:
    """u ↦ the 6 values of :func:`smoothstep_all_numpy` for one sample, as scalar SX."""
    c = _coeffs(degree)
    u = ca.SX.sym("u")
    uc = clip(u, 0.0, 1.0)
    powers = [uc ** k for k in range(degree + 2)]                # pow, as numpy's ** does
    outside = ca.logic_or(u <= 0.0, u >= 1.0)                     # NaN is neither: it stays NaN
    cols = [sum((powers[k] * c[k, d] for k in range(degree + 2) if c[k, d] != 0.0), ca.SX(0.0)) for d in range(6)]
    cols[1:5] = [ca.if_else(outside, 0.0, col) for col in cols[1:5]]
    return ca.Function(f"smoothstep{degree}", [u], [ca.vertcat(*cols)])


def _smoothstep_kernel(degree: int, m: int) -> Kernel:
    def build():
        return over_rows(smoothstep_row_function(degree), m), [(m,)], [(m, 6)]
    return kernel(("smoothstep", degree, m), build)


on_warm_up(lambda m: [_smoothstep_kernel(7, k) for k in range(1, m + 1)])   # the figure-8 ramps take subsets


def smoothstep_all_numpy(u, degree: int = 7) -> np.ndarray:
    """Reference form of :func:`smoothstep_all` (numpy, any shape of ``u``)."""
    u = np.asarray(u, dtype=float)
    out = np.moveaxis(_powers(u, degree) @ _coeffs(degree), -1, 0)
    out[1:5, (u <= 0.0) | (u >= 1.0)] = 0.0
    return out


def smoothstep(u, degree: int = 7, n_derivs: int = 4) -> np.ndarray:
    """(n_derivs + 1, M): s(u) and ds/du … for u clipped to [0, 1] (derivatives 0 outside)."""
    return smoothstep_all(u, degree)[: n_derivs + 1]


def smoothstep_integral(u, degree: int = 7) -> np.ndarray:
    """∫₀ᵘ s(x) dx for u in [0, 1] (equals 1/2 at u = 1 for every degree)."""
    return smoothstep_all(u, degree)[5]


@lru_cache(maxsize=None)
def peak_factors(degree: int = 7) -> tuple[float, float]:
    """(max |s'|, max |s''|) over [0, 1]: a move of length d over T peaks at d/T·s'_max, d/T²·s''_max."""
    u = np.linspace(0.0, 1.0, 20001)
    d = smoothstep(u, degree, 2)
    return float(np.abs(d[1]).max()), float(np.abs(d[2]).max())
