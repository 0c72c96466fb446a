"""Simple mission segments: hold a point, straight-line goto, vertical takeoff/landing, and a
sequence that chains any trajectories end to end."""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from onboard.control.kernels import MAX_ROWS, Kernel, kernel, on_warm_up, over_rows
from onboard.control.trajectories.smoothstep import peak_factors, smoothstep, smoothstep_row_function
from onboard.control.trajectories.template import FlatOutputs, Trajectory, as_times
from onboard.errors import ConfigError


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be > 0, got {value!r}")
    return float(value)


class Goto:
    """Straight line from ``start`` to ``goal`` (yaw interpolated alike) along a smoothstep.

    ``degree=5`` is the minimum-jerk profile, ``degree=7`` (default) the minimum-snap one, whose
    jerk is zero at both ends so the reference body rates do not step. The duration is the
    shortest that keeps the peak speed <= ``v_max_m_s`` and the peak acceleration <= ``a_max_m_s2``.
    """

    def __init__(self, start_enu_m, goal_enu_m, *, v_max_m_s: float = 1.0, a_max_m_s2: float = 2.0,
                 yaw_start_rad: float = 0.0, yaw_goal_rad: float | None = None,
                 yaw_rate_max_rad_s: float = 1.0, degree: int = 7, duration_s: float | None = None):
        self.start_enu_m = np.asarray(start_enu_m, dtype=float).reshape(3)
        self.goal_enu_m = np.asarray(goal_enu_m, dtype=float).reshape(3)
        self.yaw_start_rad = float(yaw_start_rad)
        yaw_goal = self.yaw_start_rad if yaw_goal_rad is None else float(yaw_goal_rad)
        # shortest way round
        self.yaw_delta_rad = (yaw_goal - self.yaw_start_rad + math.pi) % (2 * math.pi) - math.pi
        self.degree = degree
        dist = float(np.linalg.norm(self.goal_enu_m - self.start_enu_m))
        s1, s2 = peak_factors(degree)
        if duration_s is None:
            duration_s = max(s1 * dist / _positive("v_max_m_s", v_max_m_s),
                             math.sqrt(s2 * dist / _positive("a_max_m_s2", a_max_m_s2)),
                             s1 * abs(self.yaw_delta_rad) / _positive("yaw_rate_max_rad_s", yaw_rate_max_rad_s),
                             0.1)
        self.duration_s = _positive("duration_s", duration_s)

    def sample(self, t_s) -> FlatOutputs:
        """The flat outputs at ``t_s``: a CasADi kernel (onboard/control/kernels.py) evaluates
        :meth:`sample_numpy`'s arithmetic when there are 1 to MAX_ROWS times."""
        t = as_times(t_s)
        if t.shape[0] == 0 or t.shape[0] > MAX_ROWS:
            return self.sample_numpy(t)
        delta = self.goal_enu_m - self.start_enu_m
        if self.yaw_delta_rad == 0.0 and not delta.any() and np.isfinite(t).all():
            return _still(t, self.start_enu_m, self.yaw_start_rad)     # a hold: the same numbers, no arithmetic
        *pos, yaw = _goto_kernel(self.degree, t.shape[0])(t, self.duration_s, self.start_enu_m, delta,
                                                          self.yaw_start_rad, self.yaw_delta_rad)
        return FlatOutputs(t, *(p.copy() for p in pos), *(yaw[:, i].copy() for i in range(3)))

    def sample_numpy(self, t_s) -> FlatOutputs:
        """Reference form of :meth:`sample` (numpy)."""
        t = as_times(t_s)
        s = smoothstep(t / self.duration_s, self.degree)
        s *= (1.0 / self.duration_s) ** np.arange(5)[:, None]
        pos = s[:, :, None] * (self.goal_enu_m - self.start_enu_m)
        pos[0] += self.start_enu_m
        yaw = s[:3] * self.yaw_delta_rad
        yaw[0] += self.yaw_start_rad
        return FlatOutputs.from_derivatives(t, pos, yaw)


def _still(t: np.ndarray, pos_enu_m: np.ndarray, yaw_rad: float) -> FlatOutputs:
    """Flat outputs of standing still at ``pos_enu_m`` (what the smoothstep gives for a zero move)."""
    m = t.shape[0]
    pos = np.empty((m, 3))
    pos[:] = pos_enu_m
    yaw = np.empty(m)
    yaw[:] = yaw_rad
    return FlatOutputs(t, pos, np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3)), np.zeros((m, 3)), yaw,
                       np.zeros(m), np.zeros(m))


def _goto_kernel(degree: int, m: int) -> Kernel:
    """Goto.sample_numpy's arithmetic per time, over m times."""
    def build():
        t, duration, yaw0, dyaw = ca.SX.sym("t"), ca.SX.sym("duration"), ca.SX.sym("yaw0"), ca.SX.sym("dyaw")
        start, delta = ca.SX.sym("start", 3), ca.SX.sym("delta", 3)
        s = smoothstep_row_function(degree)(t / duration)
        scale = 1.0 / duration
        s = [s[0]] + [s[k] * scale ** k for k in range(1, 5)]        # d^k/dt^k = d^k/du^k / T^k
        pos = [ca.vertcat(*(s[k] * delta[i] + (start[i] if k == 0 else 0.0) for i in range(3))) for k in range(5)]
        yaw = ca.vertcat(s[0] * dyaw + yaw0, s[1] * dyaw, s[2] * dyaw)
        row = ca.Function(f"goto{degree}", [t, duration, start, delta, yaw0, dyaw], pos + [yaw])
        return over_rows(row, m, [False] + [True] * 5), [(m,), (), (3,), (3,), (), ()], [(m, 3)] * 5 + [(m, 3)]
    return kernel(("goto", degree, m), build)


on_warm_up(lambda m: [_goto_kernel(degree, m) for degree in (5, 7)])


class Hold(Goto):
    """Hover at a point for ``duration_s``."""

    def __init__(self, pos_enu_m, duration_s: float, yaw_rad: float = 0.0):
        super().__init__(pos_enu_m, pos_enu_m, yaw_start_rad=yaw_rad, duration_s=duration_s)


def takeoff(ground_enu_m, height_m: float, *, v_max_m_s: float = 0.5, a_max_m_s2: float = 1.0,
            yaw_rad: float = 0.0) -> Goto:
    """Vertical climb from ``ground_enu_m`` to ``height_m`` above it."""
    g = np.asarray(ground_enu_m, dtype=float)
    return Goto(g, g + [0.0, 0.0, _positive("height_m", height_m)], v_max_m_s=v_max_m_s,
                a_max_m_s2=a_max_m_s2, yaw_start_rad=yaw_rad)


def land(pos_enu_m, ground_z_m: float = 0.0, *, v_max_m_s: float = 0.3, a_max_m_s2: float = 1.0,
         yaw_rad: float = 0.0) -> Goto:
    """Vertical descent from ``pos_enu_m`` down to ``ground_z_m``."""
    p = np.asarray(pos_enu_m, dtype=float)
    return Goto(p, [p[0], p[1], ground_z_m], v_max_m_s=v_max_m_s, a_max_m_s2=a_max_m_s2, yaw_start_rad=yaw_rad)


class Sequence:
    """Trajectories flown one after another; each starts where (and when) the previous ends."""

    def __init__(self, parts: list[Trajectory]):
        if not parts:
            raise ConfigError("a trajectory sequence needs at least one part")
        self.parts = list(parts)
        self.start_times_s = np.concatenate([[0.0], np.cumsum([p.duration_s for p in self.parts])])
        self.duration_s = float(self.start_times_s[-1])

    def sample(self, t_s) -> FlatOutputs:
        t = as_times(t_s)
        idx = np.clip(np.searchsorted(self.start_times_s, t, side="right") - 1, 0, len(self.parts) - 1)
        out = None
        for i in np.unique(idx):
            sel = idx == i
            f = self.parts[i].sample(t[sel] - self.start_times_s[i])
            if out is None:
                out = FlatOutputs(*(np.zeros((t.shape[0],) + getattr(f, k).shape[1:])
                                    for k in FlatOutputs.__dataclass_fields__))
            for k in FlatOutputs.__dataclass_fields__:
                getattr(out, k)[sel] = getattr(f, k)
        out.t_s = t
        return out
