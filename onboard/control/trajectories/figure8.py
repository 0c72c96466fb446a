"""The 8-figure: a lemniscate of Gerono flown at a constant phase rate, with smooth ramps.

    x = cx + A sin φ,   y = cy + (W/2) sin 2φ,   z = height,     A = length/2, W = width

(x⁴ = x² − y² after scaling: Gerono's lemniscate). The speed is φ̇ √(A² cos²φ + W² cos²2φ); both
terms peak at the crossing point φ = kπ, so with the cruise phase rate ω = v_max / √(A² + W²) the
peak speed is exactly ``v_max_m_s``. The phase rate ramps up from 0 (start in hover at the
centre) and back down to 0 with the degree-7 smoothstep, so position is C⁴ (snap continuous)
and the vehicle ends in hover at the centre after ``loops`` full loops.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from onboard.control.kernels import MAX_ROWS, Kernel, kernel, on_warm_up, over_rows
from onboard.control.trajectories.smoothstep import smoothstep_all
from onboard.control.trajectories.template import FlatOutputs, as_times
from onboard.errors import ConfigError


def compose_derivs(f: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Time derivatives 0..4 of f(φ(t)) (Faà di Bruno) from f: (5, M, …) derivatives wrt φ and
    phi: (5, M) the derivatives of φ(t)."""
    p1, p2, p3, p4 = phi[1], phi[2], phi[3], phi[4]
    bell = np.zeros((5, 5) + p1.shape)
    bell[0, 0] = 1.0
    bell[1, 1] = p1
    bell[2, 1], bell[2, 2] = p2, p1 * p1
    bell[3, 1], bell[3, 2], bell[3, 3] = p3, 3 * p1 * p2, bell[2, 2] * p1
    bell[4, 1], bell[4, 2] = p4, 3 * p2 * p2 + 4 * p1 * p3
    bell[4, 3], bell[4, 4] = 6 * bell[2, 2] * p2, bell[2, 2] * bell[2, 2]
    return np.einsum("nkm,km...->nm...", bell, f)


class Figure8:
    """Lemniscate of Gerono with exact peak speed; see the module docstring."""

    def __init__(self, v_max_m_s: float = 1.5, length_m: float = 4.0, width_m: float | None = None,
                 centre_xy_m=(0.0, 0.0), height_m: float = 1.5, yaw_rad: float = 0.0,
                 loops: int = 1, ramp_s: float = 3.0):
        width_m = length_m / 2 if width_m is None else width_m
        for name, v in (("v_max_m_s", v_max_m_s), ("length_m", length_m), ("width_m", width_m),
                        ("ramp_s", ramp_s)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"figure8.{name} must be > 0, got {v!r}")
        if int(loops) != loops or loops < 1:
            raise ConfigError(f"figure8.loops must be a whole number >= 1, got {loops!r}")
        self.v_max_m_s = float(v_max_m_s)
        self.amp_x_m = length_m / 2
        self.width_m = float(width_m)
        self.centre_enu_m = np.array([centre_xy_m[0], centre_xy_m[1], height_m], dtype=float)
        self.yaw_rad = float(yaw_rad)
        self.omega_rad_s = self.v_max_m_s / math.hypot(self.amp_x_m, self.width_m)
        self.ramp_s = float(ramp_s)
        self.ramp_phase_rad = 0.5 * self.omega_rad_s * self.ramp_s
        total = 2 * math.pi * loops
        if self.ramp_phase_rad > math.pi / 2:
            raise ConfigError(f"figure8.ramp_s = {ramp_s} s is too long for this speed and size: the ramps "
                              f"would cover more than a quarter loop (use ramp_s <= {math.pi / self.omega_rad_s:.2f} s)")
        self.cruise_s = (total - 2 * self.ramp_phase_rad) / self.omega_rad_s
        self.duration_s = 2 * self.ramp_s + self.cruise_s
        self.period_s = 2 * math.pi / self.omega_rad_s
        self._up_scale = (1.0 / self.ramp_s ** np.arange(4))[:, None]
        self._down_scale = self._up_scale * ((-1.0) ** np.arange(4))[:, None]

    def phase(self, t: np.ndarray) -> np.ndarray:
        """(5, M): φ and its time derivatives 1..4."""
        w, tr = self.omega_rad_s, self.ramp_s
        t_down = tr + self.cruise_s
        out = np.zeros((5, t.shape[0]))
        out[0] = self.ramp_phase_rad + w * (t - tr)                     # cruise
        out[1] = w
        up = t < tr
        if up.any():
            s = smoothstep_all(t[up] / tr)
            out[0, up] = w * tr * s[5]
            out[1:, up] = w * s[:4] * self._up_scale
        down = t >= t_down
        if down.any():
            s = smoothstep_all(1.0 - np.minimum((t[down] - t_down) / tr, 1.0))
            out[0, down] = self.ramp_phase_rad + w * self.cruise_s + w * tr * (0.5 - s[5])
            out[1:, down] = w * s[:4] * self._down_scale
        return out

    def sample(self, t_s) -> FlatOutputs:
        """:meth:`sample_numpy` as a CasADi kernel (onboard/control/kernels.py) for up to MAX_ROWS times."""
        t = as_times(t_s)
        if not 0 < t.shape[0] <= MAX_ROWS:
            return self.sample_numpy(t)
        derivs = _figure8_kernel(t.shape[0])(self.phase(t).T, self.amp_x_m, 0.5 * self.width_m, self.centre_enu_m)
        still = np.zeros(t.shape[0])
        return FlatOutputs(t, *(d.copy() for d in derivs), np.full(t.shape[0], self.yaw_rad), still, still.copy())

    def sample_numpy(self, t_s) -> FlatOutputs:
        """Reference form of :meth:`sample` (numpy)."""
        t = as_times(t_s)
        phi = self.phase(t)
        s1, c1, s2, c2 = np.sin(phi[0]), np.cos(phi[0]), np.sin(2 * phi[0]), np.cos(2 * phi[0])
        a, b = self.amp_x_m, 0.5 * self.width_m
        f = np.empty((5, t.shape[0], 2))          # d^n/dφ^n of x = a sin φ, y = b sin 2φ
        f[0, :, 0], f[1, :, 0], f[2, :, 0], f[3, :, 0], f[4, :, 0] = a * s1, a * c1, -a * s1, -a * c1, a * s1
        f[0, :, 1], f[1, :, 1], f[2, :, 1] = b * s2, 2 * b * c2, -4 * b * s2
        f[3, :, 1], f[4, :, 1] = -8 * b * c2, 16 * b * s2
        pos = np.zeros((5, t.shape[0], 3))
        pos[:, :, :2] = compose_derivs(f, phi)
        pos[0] += self.centre_enu_m
        yaw = np.zeros((3, t.shape[0]))
        yaw[0] = self.yaw_rad
        return FlatOutputs.from_derivatives(t, pos, yaw)


def _figure8_kernel(m: int) -> Kernel:
    """Figure8.sample_numpy's position derivatives per time (compose_derivs written out), over m times."""
    def build():
        phi, a, b, centre = ca.SX.sym("phi", 5), ca.SX.sym("a"), ca.SX.sym("b"), ca.SX.sym("centre", 3)
        s1, c1, s2, c2 = ca.sin(phi[0]), ca.cos(phi[0]), ca.sin(2 * phi[0]), ca.cos(2 * phi[0])
        fx = [a * s1, a * c1, -a * s1, -a * c1, a * s1]                 # d^n/dφ^n of a sin φ
        fy = [b * s2, 2 * b * c2, -4 * b * s2, -8 * b * c2, 16 * b * s2]   # and of b sin 2φ
        p1, p2, p3, p4 = phi[1], phi[2], phi[3], phi[4]
        p1_2 = p1 * p1
        bell = [[1.0], [0.0, p1], [0.0, p2, p1_2], [0.0, p3, 3 * p1 * p2, p1_2 * p1],
                [0.0, p4, 3 * p2 * p2 + 4 * p1 * p3, 6 * p1_2 * p2, p1_2 * p1_2]]   # as compose_derivs

        def compose(f, n):
            return sum((bell[n][k] * f[k] for k in range(1, n + 1)), bell[n][0] * f[0])

        outs = [ca.vertcat(compose(fx, n), compose(fy, n), 0.0) for n in range(5)]
        outs[0] = outs[0] + centre
        row = ca.Function("figure8", [phi, a, b, centre], outs)
        return over_rows(row, m, [False, True, True, True]), [(m, 5), (), (), (3,)], [(m, 3)] * 5
    return kernel(("figure8", m), build)


on_warm_up(_figure8_kernel)
