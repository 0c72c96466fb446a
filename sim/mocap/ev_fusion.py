"""The simulated autopilot's own state estimate with ``--estimate ev``: its IMU fused with the
external-vision odometry it receives (what PX4's EKF2 does with EKF2_EV_CTRL, ArduPilot's EKF3
with VISO_TYPE). It never reads the truth pose: only the simulated IMU and barometer below
(which read the plant, as real sensors would) and the ODOMETRY messages.

- Simulated sensors, at the physics rate: gyro = true rate + bias + white noise; accelerometer =
  true specific force + bias + white noise; barometer = true height + noise + a slow random walk.
- Prediction: strapdown integration of the bias-corrected IMU (attitude, velocity, position).
- Correction, per vision sample: the sample is compared with the filter's own state at the
  sample's time (``time_usec`` in the autopilot's clock minus ``ev_delay_s``, PX4's
  EKF2_EV_DELAY, from a history buffer), and the innovation corrects the current state through a
  second-order observer (position → position and velocity) and a complementary attitude filter
  with gyro-bias estimation. A new ``reset_counter`` re-initialises position and attitude.
- Without vision the filter dead-reckons on the IMU (height held by the barometer) and the error
  grows; after ``no_aid_timeout_s`` (PX4 EKF2_NOAID_TOUT) the local position is invalid.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.frames import quat_multiply, rotmat_from_quat
from sim.plant_types import GRAVITY_M_S2
from sim.autopilot.estimate import Estimate
from sim.plant_types import PlantState

_E_Z = np.array([0.0, 0.0, 1.0])
_HISTORY_S = 0.5


def _exp(rotvec: np.ndarray) -> np.ndarray:
    angle = math.sqrt(float(rotvec @ rotvec))
    if angle < 1e-12:
        return np.array([1.0, *(0.5 * rotvec)])
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * rotvec / angle])


def _conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _log(q: np.ndarray) -> np.ndarray:
    q = q if q[0] >= 0 else -q
    s = math.sqrt(float(q[1:] @ q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    return 2.0 * math.atan2(s, q[0]) * q[1:] / s


@dataclass(frozen=True)
class VisionSample:
    """One ODOMETRY / VISION_POSITION_ESTIMATE, in ENU/FLU (converted by the server)."""

    t_rx_s: float               # autopilot time of arrival
    t_meas_s: float             # its time_usec, in the autopilot's clock
    pos_enu_m: np.ndarray
    quat_wxyz: np.ndarray | None
    reset_counter: int = 0


def _quat_mul_right(qs: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Hamilton product qs[i] ⊗ b of an (N, 4) array with one quaternion."""
    aw, ax, ay, az = qs[:, 0], qs[:, 1], qs[:, 2], qs[:, 3]
    bw, bx, by, bz = b
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=1)


class _History:
    """The filter's own past states (ring buffer, newest last), for delayed vision samples."""

    def __init__(self, size: int = 256):     # ≥ 0.5 s at the 250 Hz IMU rate
        self.t = np.full(size, -np.inf)
        self.pos = np.zeros((size, 3))
        self.vel = np.zeros((size, 3))
        self.quat = np.tile([1.0, 0.0, 0.0, 0.0], (size, 1))
        self._i = 0
        self.n = 0

    def clear(self) -> None:
        self.t[:] = -np.inf
        self.n = 0

    def append(self, t: float, pos, vel, quat) -> None:
        i = self._i
        self.t[i], self.pos[i], self.vel[i], self.quat[i] = t, pos, vel, quat
        self._i = (i + 1) % self.t.size
        self.n = min(self.n + 1, self.t.size)

    def nearest(self, t: float) -> int | None:
        if self.n == 0:
            return None
        return int(np.argmin(np.abs(self.t - t)))


class EvFusion:
    def __init__(self, cfg, seed: int):
        """``cfg``: :class:`sim.autopilot.config.EvCfg`."""
        self.cfg = cfg
        self._rng = np.random.default_rng(seed + 1237)
        self._gyro_bias_true = self._rng.normal(0.0, cfg.gyro_bias_rad_s, 3)
        self._acc_bias_true = self._rng.normal(0.0, cfg.acc_bias_m_s2, 3)
        self._baro_drift_m = 0.0
        self._baro_offset: float | None = None
        self.pos = np.zeros(3)
        self.vel = np.zeros(3)
        self.quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.gyro_bias = np.zeros(3)
        self.aligned_attitude = False
        self.initialised = False      # a first vision sample arrived
        self.last_ev_s = -math.inf
        self._reset_counter: int | None = None
        self._hist = _History()
        self._last_ev_update_s: float | None = None
        self.latest: Estimate | None = None
        self.delay_s = 0.0            # from the autopilot's parameter when cfg.ev_delay_s is None
        self.fuse_height = True       # vision is the height reference (else the barometer)
        self.samples = 0
        self.samples_rejected = 0
        self.resets = 0
        self._rate_flu = np.zeros(3)
        self._acc_enu = np.zeros(3)

    # ------------------------------------------------------------- sensors
    def _sensors(self, truth: PlantState, dt_s: float) -> tuple[np.ndarray, np.ndarray, float]:
        """Gyro (FLU, rad/s), accelerometer (FLU specific force, m/s²), barometer height (m)."""
        c = self.cfg
        sq = 1.0 / math.sqrt(dt_s)
        n = self._rng.standard_normal(8)
        gyro = truth.rate_flu_rad_s + self._gyro_bias_true + c.gyro_noise_rad_s_rt_hz * sq * n[0:3]
        f_flu = rotmat_from_quat(truth.quat_wxyz).T @ (truth.acc_enu_m_s2 + GRAVITY_M_S2 * _E_Z)
        acc = f_flu + self._acc_bias_true + c.acc_noise_m_s2_rt_hz * sq * n[3:6]
        self._baro_drift_m += c.baro_drift_m_rt_s * math.sqrt(dt_s) * n[6]
        baro = float(truth.pos_enu_m[2]) + self._baro_drift_m + c.baro_noise_m * n[7]
        return gyro, acc, baro

    # ------------------------------------------------------------- predict
    def push(self, truth: PlantState, dt_s: float) -> Estimate:
        """One physics step: read the simulated IMU/baro, propagate; return the estimate."""
        gyro, acc, baro = self._sensors(truth, dt_s)
        if not self.aligned_attitude:
            # At power-on, at rest: tilt from the accelerometer; yaw as the magnetometer gives it
            # (the true heading plus its error), until the first vision sample sets it.
            self.quat = self._level_from(acc, truth.quat_wxyz)
            self.aligned_attitude = True
        w = gyro - self.gyro_bias
        self.quat = quat_multiply(self.quat, _exp(w * dt_s))
        self.quat /= np.linalg.norm(self.quat)
        a = rotmat_from_quat(self.quat) @ acc - GRAVITY_M_S2 * _E_Z
        aiding = self._ev_fresh(truth.t_s)
        if truth.on_ground and not aiding:
            a, self.vel = np.zeros(3), np.zeros(3)   # landed: zero-velocity update (land detector)
        self.pos = self.pos + self.vel * dt_s + 0.5 * a * dt_s * dt_s
        self.vel = self.vel + a * dt_s
        if self.initialised and aiding and self.fuse_height:
            # learn the barometer's offset to the vision height while vision is fused
            self._baro_offset = baro - self.pos[2] if self._baro_offset is None else \
                self._baro_offset + 0.002 * (baro - self.pos[2] - self._baro_offset)
        elif self.initialised:
            # no vision (or not as the height reference): the barometer holds the height
            if self._baro_offset is None:
                self._baro_offset = baro - self.pos[2]
            err = baro - self._baro_offset - self.pos[2]
            g = self.cfg.baro_gain_1_s
            self.pos[2] += 2.0 * g * dt_s * err
            self.vel[2] += g * g * dt_s * err
        self._rate_flu, self._acc_enu = w, a
        self._hist.append(truth.t_s, self.pos, self.vel, self.quat)
        self.latest = Estimate(t_s=truth.t_s, pos_enu_m=self.pos.copy(), vel_enu_m_s=self.vel.copy(),
                               quat_wxyz=self.quat.copy(), rate_flu_rad_s=w.copy(), acc_enu_m_s2=a.copy())
        return self.latest

    def _level_from(self, acc_flu: np.ndarray, q_true: np.ndarray) -> np.ndarray:
        yaw = math.atan2(2 * (q_true[0] * q_true[3] + q_true[1] * q_true[2]),
                         1 - 2 * (q_true[2] ** 2 + q_true[3] ** 2)) + self._rng.normal(0.0, self.cfg.mag_yaw_error_rad)
        g = acc_flu / max(np.linalg.norm(acc_flu), 1e-6)
        roll, pitch = math.atan2(g[1], g[2]), math.atan2(-g[0], math.hypot(g[1], g[2]))
        return quat_multiply(quat_multiply(_exp(np.array([0, 0, yaw])), _exp(np.array([0, pitch, 0]))),
                             _exp(np.array([roll, 0, 0])))

    # ------------------------------------------------------------- correct
    def on_vision(self, s: VisionSample) -> bool:
        """Fuse one vision sample; False if it was refused (from the future, too old, NaN)."""
        c = self.cfg
        t_meas = s.t_meas_s - (self.delay_s if c.ev_delay_s is None else c.ev_delay_s)
        if not (np.all(np.isfinite(s.pos_enu_m)) and s.t_rx_s - _HISTORY_S <= t_meas <= s.t_rx_s + 0.05):
            self.samples_rejected += 1
            return False
        self.samples += 1
        if not self.initialised or s.reset_counter != self._reset_counter:
            if self.initialised:
                self.resets += 1
            self._reset_counter = s.reset_counter
            self.pos = s.pos_enu_m.copy()
            if s.quat_wxyz is not None:
                self.quat = s.quat_wxyz.copy()
            if not self.initialised:
                self.vel = np.zeros(3)
            self.initialised = True
            self._hist.clear()
            self.last_ev_s = s.t_rx_s
            self._last_ev_update_s = s.t_rx_s
            return True
        h = self._hist.nearest(t_meas)
        if h is not None and abs(self._hist.t[h] - t_meas) > 0.05:
            h = None
        dt = float(np.clip(s.t_rx_s - (self._last_ev_update_s or s.t_rx_s), 1e-3, 0.1)) or 0.01
        self._last_ev_update_s = s.t_rx_s
        self.last_ev_s = s.t_rx_s
        e_p = s.pos_enu_m - (self._hist.pos[h] if h is not None else self.pos)
        if not self.fuse_height:
            e_p[2] = 0.0
        wn, zeta = c.pos_bandwidth_rad_s, 0.9
        k_p, k_v = min(1.0, 2 * zeta * wn * dt), wn * wn * dt
        self.pos = self.pos + k_p * e_p
        self.vel = self.vel + k_v * e_p
        hist = self._hist          # keep the history consistent with the correction
        hist.pos += k_p * e_p
        hist.vel += k_v * e_p
        if s.quat_wxyz is not None:
            q_ref = hist.quat[h] if h is not None else self.quat
            theta = _log(quat_multiply(_conj(q_ref), s.quat_wxyz))    # body-frame error
            k_q = min(1.0, c.att_bandwidth_rad_s * dt)
            corr = _exp(k_q * theta)
            self.quat = quat_multiply(self.quat, corr)
            self.quat /= np.linalg.norm(self.quat)
            hist.quat = _quat_mul_right(hist.quat, corr)
            self.gyro_bias = self.gyro_bias - c.gyro_bias_gain * dt * theta
        return True

    def _ev_fresh(self, now_s: float) -> bool:
        return now_s - self.last_ev_s <= self.cfg.ev_timeout_s

    # ------------------------------------------------------------- status
    def local_position_valid(self, now_s: float) -> bool:
        return self.initialised and now_s - self.last_ev_s <= self.cfg.no_aid_timeout_s

    def aiding(self, now_s: float) -> bool:
        """Vision is being fused (recent sample)."""
        return self.initialised and self._ev_fresh(now_s)
