"""Morphing mechanism: DS3230 servo -> turntable -> nylon cord -> four springs -> ring size L(t).

Geometry: one cord runs around the square ring over the four modules' pulleys; each side has one
gap closed against one spring. Winding a cord length x shortens every gap by x/4, so
L = L_max - x/4 (x > 0). At L_max the springs are relaxed (x <= 0 is slack cord). Every spring
carries the cord tension T = k (L_max - L); the servo sees the load torque T * r.

Servo (continuous rotation): speed command c = (pulse - neutral)/span in [-1, 1], + winds,
zero within the dead band around neutral;
no-load speed c * w0 reached with a first-order lag; winding is limited by the torque-speed
line w <= w0 (1 - tau_load / tau_stall). An obstruction of width w (a grasped object) stops the
contraction at L = w: the servo stalls, pressing with a torque proportional to its command
(full stall torque from 25 % command; an assumption). With no pulses the geared servo holds.

Consistency with the paper's first-order model: in the linear region (|L_ref - L| < sigma * v_max)
the firmware's P law commands dL/dt = (L_ref - L)/sigma and the servo delivers it up to the
5 ms lag, the 10 ms pulse frame and the loop's sampling, so L(t) is first order with time constant sigma. Larger steps
are first rate-limited at v_max = r w0 / 4 = 80.6 mm/s (about 1.6 s from L to S size).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from onboard.errors import ConfigError


@dataclass(frozen=True)
class MechanicsParams:
    size_max_m: float = 0.414              # L size, springs relaxed
    size_min_m: float = 0.284              # S size, mechanical end stop (springs retracted)
    spring_rate_n_m: float = 86.8          # per spring: wire 0.7 mm, OD 11 mm, 180 mm free length,
                                           # 25 active coils (assumed), G = 79 GPa
    gaps: int = 4                          # gaps (= springs) along the cord
    turntable_radius_m: float = 0.040      # cord drum radius (assumed)
    servo_stall_torque_n_m: float = 3.43   # DS3230: 35 kg*cm
    servo_no_load_speed_rad_s: float = 8.06  # DS3230: 0.13 s/60 deg at 6.8 V
    servo_lag_s: float = 0.005             # speed-loop lag inside the servo
    pulse_neutral_us: float = 1500.0
    pulse_span_us: float = 500.0
    pulse_deadband_us: float = 3.0         # no motion within +-3 us of neutral (DS-series datasheets)
    full_grip_command: float = 0.25        # command at which a stalled servo gives full torque
    cord_slack_max_m: float = 0.05
    sensor_adc_at_min: float = 102.0       # potentiometer: 0.5 V at S size (AVCC 5 V)
    sensor_adc_at_max: float = 921.0       # 4.5 V at L size

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(f"MechanicsParams.{f.name} must be a positive finite number, got {v!r}")
        if self.size_min_m >= self.size_max_m:
            raise ConfigError("MechanicsParams.size_min_m must be below size_max_m")

    @property
    def size_rate_max_m_s(self) -> float:
        """Size rate at full servo speed and no load."""
        return self.turntable_radius_m * self.servo_no_load_speed_rad_s / self.gaps


class ServoMechanics:
    """State and integration of the mechanism. Not thread-safe: the owner locks."""

    MAX_SUBSTEP_S = 0.0005

    def __init__(self, params: MechanicsParams | None = None, initial_size_m: float | None = None):
        self.params = p = params or MechanicsParams()
        size = p.size_max_m if initial_size_m is None else initial_size_m
        if not p.size_min_m <= size <= p.size_max_m:
            raise ConfigError(f"initial_size_m {size} outside [{p.size_min_m}, {p.size_max_m}]")
        self.wound_m = (p.size_max_m - size) * p.gaps
        self.omega_rad_s = 0.0
        self.command = 0.0
        self.obstruction_min_size_m: float | None = None
        self.time_s = 0.0

    @property
    def size_m(self) -> float:
        p = self.params
        return p.size_max_m - max(self.wound_m, 0.0) / p.gaps

    @property
    def stalled(self) -> bool:
        return self.wound_m >= self._wound_max_m() - 1e-12 and self.command > 0

    def cord_tension_n(self) -> float:
        p = self.params
        spring = p.spring_rate_n_m * (p.size_max_m - self.size_m)
        if self.stalled and self.obstruction_min_size_m is not None:
            grip = p.servo_stall_torque_n_m * min(1.0, self.command / p.full_grip_command)
            return max(spring, grip / p.turntable_radius_m)
        return spring

    def set_obstruction(self, min_size_m: float | None) -> None:
        """An object of this width in the grabbing area (None: nothing). An object cannot be
        wider than the ring it is placed in, so it takes effect at min(width, current size)."""
        self.obstruction_min_size_m = None if min_size_m is None else min(min_size_m, self.size_m)

    def sensor_adc(self) -> float:
        """Potentiometer output in ADC counts (float, not yet quantised)."""
        p = self.params
        frac = (self.size_m - p.size_min_m) / (p.size_max_m - p.size_min_m)
        return p.sensor_adc_at_min + frac * (p.sensor_adc_at_max - p.sensor_adc_at_min)

    def _wound_max_m(self) -> float:
        p = self.params
        floor_m = p.size_min_m
        if self.obstruction_min_size_m is not None:
            floor_m = max(floor_m, min(self.obstruction_min_size_m, p.size_max_m))
        return (p.size_max_m - floor_m) * p.gaps

    def step(self, dt_s: float, pulse_us: float) -> None:
        """Advance by dt_s with the given servo pulse width (<= 0: no pulse)."""
        p = self.params
        if pulse_us > 0 and abs(pulse_us - p.pulse_neutral_us) > p.pulse_deadband_us:
            self.command = max(-1.0, min(1.0, (pulse_us - p.pulse_neutral_us) / p.pulse_span_us))
        else:
            self.command = 0.0
        n = max(1, math.ceil(dt_s / self.MAX_SUBSTEP_S))
        h = dt_s / n
        alpha = 1.0 - math.exp(-h / p.servo_lag_s)
        for _ in range(n):
            w_cmd = self.command * p.servo_no_load_speed_rad_s
            load = p.spring_rate_n_m * (p.size_max_m - self.size_m) * p.turntable_radius_m
            w_wind_max = p.servo_no_load_speed_rad_s * max(0.0, 1.0 - load / p.servo_stall_torque_n_m)
            w_cmd = min(w_cmd, w_wind_max)
            self.omega_rad_s += (w_cmd - self.omega_rad_s) * alpha
            self.wound_m += p.turntable_radius_m * self.omega_rad_s * h
            hi, lo = self._wound_max_m(), -p.cord_slack_max_m
            if self.wound_m >= hi:
                self.wound_m, self.omega_rad_s = hi, min(self.omega_rad_s, 0.0)
            elif self.wound_m <= lo:
                self.wound_m, self.omega_rad_s = lo, max(self.omega_rad_s, 0.0)
        self.time_s += dt_s
