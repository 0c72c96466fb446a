"""The simulator's truth trajectory, for the judge (tests, benches), never for the vehicle.

``ringrotor-sim vehicle --truth-log FILE`` writes the plant's TRUE pose at ``RATE_HZ`` as CSV,
each row stamped with the host's monotonic clock (``time.monotonic()``, shared by every process
on the machine, so it lines up with the onboard service's flight-log stamps) and the sim time.
Tests and benches read it with :func:`read_truth_log` and judge tracking with
:func:`tracking_error_m`: truth position against the service's reference at the same instant,
not the service's own (noisy, late) estimate. Nothing under ``onboard/`` reads this file.
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

RATE_HZ = 100.0
COLUMNS = ("t_mono_s", "t_sim_s", "x_enu_m", "y_enu_m", "z_enu_m", "qw", "qx", "qy", "qz", "size_m")
_FLUSH_S = 0.5


class TruthLogWriter:
    """Appends one row per ``1 / RATE_HZ`` of sim time; flushed every 0.5 s and at close."""

    def __init__(self, path: str | Path, physics_dt_s: float):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._every = max(1, int(round(1.0 / (RATE_HZ * physics_dt_s))))
        self._f = open(self.path, "w", encoding="ascii")
        self._f.write(",".join(COLUMNS) + "\n")
        self._last_flush = time.monotonic()
        self.rows = 0

    def record(self, step: int, t_sim_s: float, state) -> None:
        """After physics step ``step``; ``state()`` gives the plant's true state (pos_enu_m,
        quat_wxyz, size_m) and is called only for the steps that are logged."""
        if step % self._every:
            return
        now = time.monotonic()
        truth = state()
        p, q = truth.pos_enu_m, truth.quat_wxyz
        self._f.write(f"{now:.6f},{t_sim_s:.4f},{p[0]:.5f},{p[1]:.5f},{p[2]:.5f},"
                      f"{q[0]:.6f},{q[1]:.6f},{q[2]:.6f},{q[3]:.6f},{truth.size_m:.5f}\n")
        self.rows += 1
        if now - self._last_flush > _FLUSH_S:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


@dataclass(frozen=True)
class TruthTrack:
    t_mono_s: np.ndarray      # (N,) host monotonic clock
    t_sim_s: np.ndarray       # (N,)
    pos_enu_m: np.ndarray     # (N, 3)
    quat_wxyz: np.ndarray     # (N, 4)
    size_m: np.ndarray        # (N,)

    def __len__(self) -> int:
        return int(self.t_mono_s.size)

    def pos_at(self, t_mono_s: np.ndarray) -> np.ndarray:
        """True position at each instant (linear between rows; NaN outside the recording or
        across a gap longer than 0.1 s, e.g. the sim descheduled)."""
        t = np.asarray(t_mono_s, dtype=float)
        out = np.column_stack([np.interp(t, self.t_mono_s, self.pos_enu_m[:, k]) for k in range(3)])
        k = np.clip(np.searchsorted(self.t_mono_s, t), 1, max(1, len(self) - 1))
        gap = self.t_mono_s[k] - self.t_mono_s[k - 1] if len(self) > 1 else np.full(t.shape, math.inf)
        bad = (t < self.t_mono_s[0]) | (t > self.t_mono_s[-1]) | (gap > 0.1)
        out[bad] = np.nan
        return out


    def sim_speed(self) -> tuple[float, float]:
        """(sim time / host time over the recording, the slowest 1 s of it): the simulator's
        fraction of real time. Below 1 the world runs in slow motion for the flight computer,
        whose clock is the host's: the vehicle lags its reference and the servo board (paced to
        the host clock) moves faster than the world. NaN when the recording is shorter than 1 s."""
        t, s = self.t_mono_s, self.t_sim_s
        if len(self) < 2 or t[-1] - t[0] <= 0:
            return math.nan, math.nan
        grid = np.arange(t[0], max(t[0], t[-1] - 1.0), 0.25)
        slowest = float(np.min(np.interp(grid + 1.0, t, s) - np.interp(grid, t, s))) if grid.size else math.nan
        return float((s[-1] - s[0]) / (t[-1] - t[0])), slowest


def read_truth_log(path: str | Path) -> TruthTrack:
    """The rows written so far (a cut-off last line is dropped)."""
    text = Path(path).read_text(encoding="ascii")
    lines = text.splitlines()
    if not lines or lines[0].split(",") != list(COLUMNS):
        raise ValueError(f"{path}: not a truth log (header {lines[:1]})")
    if not text.endswith("\n"):
        lines = lines[:-1]
    rows = [line.split(",") for line in lines[1:]]
    a = np.array([r for r in rows if len(r) == len(COLUMNS)], dtype=float).reshape(-1, len(COLUMNS))
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    return TruthTrack(a[:, 0], a[:, 1], a[:, 2:5], a[:, 5:9], a[:, 9])


def tracking_error_m(truth: TruthTrack, t_s: np.ndarray, ref_pos_enu_m: np.ndarray) -> np.ndarray:
    """|true position - reference| at the reference's instants (service monotonic clock); NaN
    where the truth log does not cover the instant (callers check the coverage)."""
    return np.linalg.norm(truth.pos_at(t_s) - np.asarray(ref_pos_enu_m, dtype=float), axis=1)
