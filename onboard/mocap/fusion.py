"""The onboard state estimate of ``[mocap] state_source = "onboard"``: motion capture fused with
the autopilot's IMU on the onboard computer.

:class:`MocapImuFilter` is the algorithm, pure (no clock, no threads, no I/O: the caller passes
every time, on one clock — the service's ``time.monotonic()``). The glue that feeds it from the
mocap source and the MAVLink link is :class:`onboard.mocap.runtime.OnboardFusion`.

Position and velocity: one Kalman filter per ENU axis, states ``[p, v, c]``:

- by default (and whenever no accelerometer sample came for ``imu_timeout_s``): a
  constant-acceleration model, ``c`` the acceleration itself (its rate, the jerk, white noise);
- with ``use_accel``, the IMU's acceleration as input (HIGHRES_IMU: specific force FLU, rotated
  to ENU with the filter's attitude, minus gravity): ``ṗ = v``, ``v̇ = a_imu − c``, ``c`` the
  accelerometer's bias in ENU (a slow random walk); the mocap corrects the drift, as PX4's EKF2
  does with external vision. Off by default: the samples are placed on this computer's clock by
  their arrival, which holds on the vehicle, but a simulator running slower than real time
  (HIL on a loaded host) measures accelerations per sim second, and the filter then disagrees
  with the mocap.

Every mocap position enters at its **capture time** (the mocap system's frame clock mapped onto
ours, minus its own latency: :class:`onboard.mocap.forward.MocapForwarder` computes it), not at
its arrival: the filter's state lives at the newest capture time, and :meth:`output` predicts
it to the time asked (the frame's arrival, a few ms later; at most ``max_predict_s``) with the
IMU samples received since, as EKF2's output predictor does. The interval between two frames
is the cameras' own: their frame numbers over the capture rate (:class:`FrameClock`), exact on
a real system, and the only clock that stays right when a simulator falls behind real time
(its frames then arrive, and are stamped, late and bunched, but are still one capture period
apart in the vehicle's time). The three axes share one covariance (same model, same
measurement times and noise).

Attitude: the newest mocap attitude (at its capture time), turned forward to the time asked
with the newest gyro rate. Body rates: the newest gyro (HIGHRES_IMU, ATTITUDE_QUATERNION or the
autopilot's ODOMETRY: whichever came last).
"""
from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from onboard.frames import quat_from_rotvec, quat_multiply, rotmat_from_quat

GRAVITY_ENU_M_S2 = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class FusionTuning:
    """Noise model (1-sigma, SI). The defaults fit a mocap of ~0.2-0.5 mm noise at 100-240 Hz
    and a flight controller's MEMS IMU read over MAVLink at 50-200 Hz."""

    pos_std_m: float = 0.0005             # mocap position noise per axis
    jerk_psd: float = 400.0               # no IMU: white-noise jerk, (m/s³)²/Hz
    accel_psd: float = 0.5                # IMU: acceleration error between samples, (m/s²)²/Hz
    bias_psd: float = 1e-3                # IMU: accelerometer bias random walk, (m/s²)²·s⁻¹/Hz
    bias_std_m_s2: float = 0.5            # IMU: initial bias uncertainty
    imu_timeout_s: float = 0.1            # no IMU sample this long: constant-acceleration model
    max_gap_s: float = 0.5                # mocap frames further apart: the filter restarts
    max_predict_s: float = 0.03           # output predicted at most this far past a frame's capture
    use_accel: bool = False               # the accelerometer as input (else the gyro only)

    def __post_init__(self):
        for name in ("pos_std_m", "jerk_psd", "accel_psd", "bias_psd", "bias_std_m_s2", "imu_timeout_s",
                     "max_gap_s", "max_predict_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"fusion {name} must be finite and > 0, got {v!r}")


class FrameClock:
    """The capture interval between mocap frames from their frame numbers. ``rate_hz`` is the
    streamed rate; a system streaming every k-th camera frame (QTM ``frequency:n`` below the
    camera rate) numbers them k apart: k is learnt as the commonest step of the recent frames."""

    def __init__(self, rate_hz: float, window: int = 64):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self._steps: collections.deque[int] = collections.deque(maxlen=window)
        self._last: int | None = None

    def interval_s(self, frame_number: int) -> float | None:
        """Capture time since the previous frame; None for the first, or when the numbering did
        not move forward (a restart of the mocap system)."""
        last, self._last = self._last, int(frame_number)
        if last is None or frame_number <= last:
            self._steps.clear()
            return None
        step = int(frame_number) - last
        self._steps.append(step)
        k = collections.Counter(self._steps).most_common(1)[0][0]
        return step / (k * self.rate_hz)


@dataclass(frozen=True)
class FusedState:
    t_s: float                    # the instant the state refers to
    pos_enu_m: np.ndarray
    vel_enu_m_s: np.ndarray
    quat_wxyz: np.ndarray         # body FLU → world ENU
    rate_flu_rad_s: np.ndarray
    imu_aided: bool               # velocity from the accelerometer (else the mocap alone)


class MocapImuFilter:
    """Mocap positions/attitudes at capture time + IMU → position, velocity, attitude, rates."""

    def __init__(self, tuning: FusionTuning | None = None, imu_history: int = 256):
        self.tuning = tuning or FusionTuning()
        self._imu: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=imu_history)
        self._gyro_t = -math.inf
        self._gyro = np.zeros(3)
        self.reset()
        self.updates = 0
        self.rejected = 0         # out of order or not finite
        self.restarts = 0         # a gap over max_gap_s (or reset())

    # ----------------------------------------------------------------- inputs
    def reset(self) -> None:
        """Forget the mocap track (e.g. after a jump): the next frame starts it again."""
        self._t: float | None = None       # capture time of the newest fused frame
        self._x = np.zeros((3, 3))         # per axis [p, v, c]
        self._P = np.zeros((3, 3))
        self._imu_mode = False
        self._quat: np.ndarray | None = None
        self._quat_t = -math.inf
        self._last_u = np.zeros(3)

    def add_gyro(self, t_s: float, rate_flu_rad_s) -> None:
        """A body-rate reading (rad/s, FLU), received at ``t_s``."""
        r = np.asarray(rate_flu_rad_s, dtype=float)
        if t_s >= self._gyro_t and r.shape == (3,) and np.all(np.isfinite(r)):
            self._gyro_t, self._gyro = t_s, r

    def add_imu(self, t_s: float, specific_force_flu_m_s2, rate_flu_rad_s) -> None:
        """One IMU sample at ``t_s`` (accelerometer FLU m/s², gyro FLU rad/s). Needs the attitude,
        so samples before the first mocap frame only give their rate."""
        f = np.asarray(specific_force_flu_m_s2, dtype=float)
        self.add_gyro(t_s, rate_flu_rad_s)
        if not self.tuning.use_accel or self._quat is None or f.shape != (3,) or not np.all(np.isfinite(f)):
            return
        if self._imu and t_s < self._imu[-1][0]:
            return
        q = self._attitude_at(t_s)
        self._imu.append((t_s, rotmat_from_quat(q) @ f + GRAVITY_ENU_M_S2))

    def add_mocap(self, t_capture_s: float, pos_enu_m, quat_wxyz=None, interval_s: float | None = None) -> bool:
        """Fuse one mocap frame taken at ``t_capture_s``; ``interval_s``: the capture time since the
        previous frame by the mocap's own count (:class:`FrameClock`; None: from the stamps).
        False if refused (older than the newest fused frame, or not finite)."""
        z = np.asarray(pos_enu_m, dtype=float)
        if z.shape != (3,) or not np.all(np.isfinite(z)) or not math.isfinite(t_capture_s):
            self.rejected += 1
            return False
        if self._t is not None and t_capture_s <= self._t:
            self.rejected += 1
            return False
        dt = None
        if self._t is not None:
            dt = interval_s if interval_s is not None and interval_s > 0 else t_capture_s - self._t
        if dt is None or dt > self.tuning.max_gap_s:
            self._start(t_capture_s, z)
        else:
            self._x, self._P = self._propagate(self._x, self._P, self._t, t_capture_s,
                                               None if self.tuning.use_accel else dt)
            self._t = t_capture_s
            self._correct(z)
        if quat_wxyz is not None:
            q = np.asarray(quat_wxyz, dtype=float)
            if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
                self._quat = q / np.linalg.norm(q)
        self._quat_t = t_capture_s
        self.updates += 1
        self._prune()
        return True

    # ----------------------------------------------------------------- output
    @property
    def t_last_capture_s(self) -> float | None:
        return self._t

    def output(self, t_s: float) -> FusedState | None:
        """The state predicted to ``t_s`` (at most ``max_predict_s`` past the newest frame; never
        before it). None before the first frame with an attitude."""
        if self._t is None or self._quat is None:
            return None
        t = min(max(t_s, self._t), self._t + self.tuning.max_predict_s)
        x, _ = self._propagate(self._x, None, self._t, t, None if self._imu_mode else t - self._t)
        return FusedState(t, x[:, 0].copy(), x[:, 1].copy(), self._attitude_at(t), self._gyro.copy(),
                          self._imu_mode)

    # ----------------------------------------------------------------- the filter
    def _start(self, t: float, z: np.ndarray) -> None:
        tu = self.tuning
        if self._t is not None:
            self.restarts += 1
        self._t = t
        self._imu_mode = self._imu_fresh(t)
        self._x = np.column_stack([z, np.zeros(3), np.zeros(3)])
        c0 = tu.bias_std_m_s2 if self._imu_mode else 5.0
        self._P = np.diag([tu.pos_std_m ** 2, 1.0, c0 ** 2])

    def _imu_fresh(self, t: float) -> bool:
        return bool(self._imu) and t - self._imu[-1][0] <= self.tuning.imu_timeout_s

    def _accel_at(self, t: float) -> np.ndarray | None:
        """The IMU acceleration (ENU, gravity removed) in effect at ``t`` (zero-order hold)."""
        last = None
        for ts, a in self._imu:
            if ts > t:
                break
            last = a
        return last

    def _segments(self, t0: float, t1: float):
        """(dt, acceleration or None) pieces of [t0, t1], split at the IMU samples inside it."""
        a = self._accel_at(t0)
        t = t0
        for ts, a_next in self._imu:
            if ts <= t0:
                continue
            if ts >= t1:
                break
            yield ts - t, a
            t, a = ts, a_next
        yield t1 - t, a

    def _propagate(self, x: np.ndarray, P: np.ndarray | None, t0: float, t1: float, dt: float | None = None):
        """State (and covariance, unless None) from t0 to t1 (over ``dt`` instead when given and
        no IMU drives it). Switches model when the IMU appears or stops, carrying the
        acceleration over so the velocity stays continuous."""
        tu = self.tuning
        x = x.copy()
        P = None if P is None else P.copy()
        imu_mode = self._imu_fresh(t1) if P is not None else self._imu_mode
        if P is not None and imu_mode != self._imu_mode:
            if imu_mode:      # c: acceleration → bias; the bias starts at 0
                x[:, 2] = 0.0
                P[2, :] = P[:, 2] = 0.0
                P[2, 2] = tu.bias_std_m_s2 ** 2
            else:             # c: bias → the last measured acceleration minus it
                x[:, 2] = self._last_u - x[:, 2]
                P[2, 2] += 4.0
            self._imu_mode = imu_mode
        segments = self._segments(t0, t1) if imu_mode or dt is None else [(dt, None)]
        for dt, a in segments:
            if dt <= 0:
                continue
            if imu_mode:
                u = a if a is not None else self._last_u
                if P is not None:
                    self._last_u = u
                s = -1.0
            else:
                u, s = np.zeros(3), 1.0
            F = np.array([[1.0, dt, s * dt * dt / 2], [0.0, 1.0, s * dt], [0.0, 0.0, 1.0]])
            x = x @ F.T
            x[:, 0] += u * dt * dt / 2
            x[:, 1] += u * dt
            if P is not None:
                if imu_mode:
                    Q = tu.accel_psd * np.array([[dt ** 3 / 3, dt ** 2 / 2, 0.0], [dt ** 2 / 2, dt, 0.0],
                                                 [0.0, 0.0, 0.0]])
                    Q[2, 2] = tu.bias_psd * dt
                else:
                    Q = tu.jerk_psd * np.array([[dt ** 5 / 20, dt ** 4 / 8, dt ** 3 / 6],
                                                [dt ** 4 / 8, dt ** 3 / 3, dt ** 2 / 2],
                                                [dt ** 3 / 6, dt ** 2 / 2, dt]])
                P = F @ P @ F.T + Q
        return x, P

    def _correct(self, z: np.ndarray) -> None:
        P = self._P
        s = P[0, 0] + self.tuning.pos_std_m ** 2
        k = P[:, 0] / s
        self._x = self._x + np.outer(z - self._x[:, 0], k)
        self._P = P - np.outer(k, P[0, :])
        self._P = 0.5 * (self._P + self._P.T)

    def _attitude_at(self, t: float) -> np.ndarray:
        q = self._quat
        dt = min(t - self._quat_t, self.tuning.max_predict_s)
        if dt != 0.0 and math.isfinite(dt) and abs(dt) <= self.tuning.max_predict_s:
            q = quat_multiply(q, quat_from_rotvec(self._gyro * dt))
            q = q / np.linalg.norm(q)
        return q.copy()

    def _prune(self) -> None:
        """Drop IMU samples no longer needed: keep the one in effect at the newest frame."""
        while len(self._imu) > 1 and self._imu[1][0] <= self._t:
            self._imu.popleft()

    def stats(self) -> dict:
        return {"updates": self.updates, "rejected": self.rejected, "restarts": self.restarts,
                "imu_aided": self._imu_mode, "imu_samples": len(self._imu)}
