"""Minimum-snap (or minimum-jerk) piecewise polynomials through waypoints (Mellinger & Kumar 2011).

Each segment i is a polynomial of degree 2r − 1 in the normalised time s = (t − t_i) / T_i (r = 4
for snap, 3 for jerk). The coefficients minimise Σ ∫ ‖d^r p / dt^r‖² dt subject to: the waypoints,
continuity of derivatives 1..r at the interior knots (the optimum is then C^(2r−2) there), and
the boundary derivatives 1..r−1 (rest-to-rest: zero). That equality-constrained QP is solved
exactly through its KKT linear system, for x, y, z and yaw at once.

Time allocation: each segment first gets the time of a trapezoidal speed profile with
``v_max_m_s`` and ``a_max_m_s2``; then all times are scaled by one factor so that the sampled
peak speed is ``v_max_m_s`` or the peak acceleration is ``a_max_m_s2``, whichever binds (for a
rest-to-rest trajectory this scaling is exact, since the solution just stretches in time).
"""
from __future__ import annotations

from math import factorial

import numpy as np

from onboard.control.trajectories.template import FlatOutputs, as_times
from onboard.errors import ConfigError

_SAMPLES_PER_SEGMENT = 200
_MIN_SEGMENT_S = 0.2


def _deriv_factors(n: int, d: int) -> np.ndarray:
    """k!/(k−d)! for k = 0..n−1 (0 where k < d)."""
    return np.array([factorial(k) / factorial(k - d) if k >= d else 0.0 for k in range(n)])


def _trapezoid_time(dist_m: np.ndarray, v_max: float, a_max: float) -> np.ndarray:
    """Time to cover dist with a trapezoidal (or triangular) speed profile."""
    d_acc = v_max * v_max / a_max
    return np.where(dist_m > d_acc, dist_m / v_max + v_max / a_max, 2.0 * np.sqrt(dist_m / a_max))


class MinSnapTrajectory:
    """Min-snap (``order=4``) or min-jerk (``order=3``) polynomial through 3D + yaw waypoints."""

    def __init__(self, waypoints_enu_m, yaw_rad=None, *, v_max_m_s: float = 2.0,
                 a_max_m_s2: float = 3.0, yaw_rate_max_rad_s: float = 1.0, order: int = 4,
                 start_vel_enu_m_s=None, end_vel_enu_m_s=None, segment_times_s=None):
        wp = np.asarray(waypoints_enu_m, dtype=float)
        if wp.ndim != 2 or wp.shape[1] != 3 or wp.shape[0] < 2 or not np.all(np.isfinite(wp)):
            raise ConfigError("waypoints_enu_m must be finite, shape (K >= 2, 3)")
        if order not in (3, 4):
            raise ConfigError(f"order must be 3 (jerk) or 4 (snap), got {order!r}")
        for name, v in (("v_max_m_s", v_max_m_s), ("a_max_m_s2", a_max_m_s2),
                        ("yaw_rate_max_rad_s", yaw_rate_max_rad_s)):
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{name} must be > 0, got {v!r}")
        yaw = np.zeros(len(wp)) if yaw_rad is None else np.unwrap(np.asarray(yaw_rad, dtype=float))
        if yaw.shape != (len(wp),):
            raise ConfigError("yaw_rad must have one value per waypoint")
        self.order = order
        self.n_coeffs = 2 * order
        self.waypoints_enu_m = wp
        self.waypoint_yaw_rad = yaw
        self.v_max_m_s = float(v_max_m_s)
        self.a_max_m_s2 = float(a_max_m_s2)
        self._points = np.column_stack([wp, yaw])                     # (K, 4)
        self._bc = np.zeros((2, order - 1, 4))                        # boundary derivs 1..r-1
        for j, v in enumerate((start_vel_enu_m_s, end_vel_enu_m_s)):
            if v is not None:
                self._bc[j, 0, :3] = np.asarray(v, dtype=float)
        if segment_times_s is not None:
            times = np.asarray(segment_times_s, dtype=float)
            if times.shape != (len(wp) - 1,) or np.any(times <= 0):
                raise ConfigError("segment_times_s must be one positive time per segment")
            self._set_times(times)
            return
        dist = np.linalg.norm(np.diff(wp, axis=0), axis=1)
        times = np.maximum.reduce([_trapezoid_time(dist, v_max_m_s, a_max_m_s2),
                                   np.abs(np.diff(yaw)) / yaw_rate_max_rad_s * 1.5,
                                   np.full(len(dist), _MIN_SEGMENT_S)])
        for _ in range(8):
            self._set_times(times)
            v_peak, a_peak = self.peak_speed_acc()
            scale = max(v_peak / v_max_m_s, np.sqrt(a_peak / a_max_m_s2))
            if abs(scale - 1.0) < 1e-4:
                break
            times = times * scale

    # ------------------------------------------------------------------ solve
    def _set_times(self, times_s: np.ndarray) -> None:
        self.segment_times_s = np.asarray(times_s, dtype=float)
        self.knot_times_s = np.concatenate([[0.0], np.cumsum(self.segment_times_s)])
        self.duration_s = float(self.knot_times_s[-1])
        coeffs = self._solve(self.segment_times_s)                    # (S, n, 4), powers of s
        n, S = self.n_coeffs, len(self.segment_times_s)
        # time-derivative coefficients d = 0..4, shifted so entry k multiplies s^k
        self._dcoeffs = np.zeros((S, 5, n, 4))
        for d in range(5):
            f = _deriv_factors(n, d)[d:]
            self._dcoeffs[:, d, : n - d] = coeffs[:, d:] * f[None, :, None] / self.segment_times_s[:, None, None] ** d

    def _solve(self, T: np.ndarray) -> np.ndarray:
        r, n, S = self.order, self.n_coeffs, len(T)
        nv = n * S
        H = np.zeros((nv, nv))
        k = np.arange(n)
        fr = _deriv_factors(n, r)
        denom = np.maximum(k[:, None] + k[None, :] - 2 * r + 1, 1)
        q_unit = np.outer(fr, fr) / denom
        for i in range(S):
            H[i * n:(i + 1) * n, i * n:(i + 1) * n] = q_unit * T[i] ** (1 - 2 * r)
        H /= np.abs(H).max()
        rows, rhs = [], []
        end_row = [_deriv_factors(n, d) for d in range(r + 1)]       # d^d/ds^d at s = 1
        start_row = [np.eye(n)[d] * factorial(d) for d in range(r + 1)]  # at s = 0

        def row(entries):
            a = np.zeros(nv)
            for seg, vec in entries:
                a[seg * n:(seg + 1) * n] += vec
            return a

        for i in range(S):                                            # waypoints
            rows += [row([(i, start_row[0])]), row([(i, end_row[0])])]
            rhs += [self._points[i], self._points[i + 1]]
        for d in range(1, r):                                         # boundary derivatives
            rows.append(row([(0, start_row[d] / T[0] ** d)]))
            rhs.append(self._bc[0, d - 1])
            rows.append(row([(S - 1, end_row[d] / T[-1] ** d)]))
            rhs.append(self._bc[1, d - 1])
        for i in range(S - 1):                                        # interior continuity
            for d in range(1, r + 1):
                rows.append(row([(i, end_row[d] / T[i] ** d), (i + 1, -start_row[d] / T[i + 1] ** d)]))
                rhs.append(np.zeros(4))
        A = np.array(rows)
        b = np.array(rhs)
        m = A.shape[0]
        kkt = np.block([[H, A.T], [A, np.zeros((m, m))]])
        sol, *_ = np.linalg.lstsq(kkt, np.vstack([np.zeros((nv, 4)), b]), rcond=None)
        return sol[:nv].reshape(S, n, 4)

    # ------------------------------------------------------------------ evaluate
    def _eval(self, t: np.ndarray) -> np.ndarray:
        """(5, M, 4): derivatives 0..4 of [x, y, z, yaw]; outside [0, duration] the ends are held."""
        seg = np.clip(np.searchsorted(self.knot_times_s, t, side="right") - 1, 0, len(self.segment_times_s) - 1)
        s = np.clip((t - self.knot_times_s[seg]) / self.segment_times_s[seg], 0.0, 1.0)
        powers = s[:, None] ** np.arange(self.n_coeffs)
        out = np.einsum("mk,mdkj->dmj", powers, self._dcoeffs[seg])
        outside = (t < 0.0) | (t > self.duration_s)
        out[1:, outside] = 0.0
        return out

    def sample(self, t_s) -> FlatOutputs:
        t = as_times(t_s)
        v = self._eval(t)
        return FlatOutputs.from_derivatives(t, v[:, :, :3], v[:3, :, 3])

    def peak_speed_acc(self) -> tuple[float, float]:
        """Sampled peak speed (m/s) and acceleration (m/s²)."""
        t = np.linspace(0.0, self.duration_s, _SAMPLES_PER_SEGMENT * len(self.segment_times_s) + 1)
        v = self._eval(t)
        return float(np.linalg.norm(v[1, :, :3], axis=1).max()), float(np.linalg.norm(v[2, :, :3], axis=1).max())
