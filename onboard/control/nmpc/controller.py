"""NmpcController: the Controller contract (onboard/control/base.py) around the RTI solver.

Failure handling: every step checks the QP status and the finiteness of the solution. On a
failure the controller returns the previous solution shifted by one control period (DEGRADED)
for at most ``max_degraded_steps`` steps, then FAILED so the caller switches to its fallback.
Thrusts are always finite and within the bounds.

Offset-free option (``config.disturbance_observer``, on by default): the estimate of
:class:`~onboard.control.nmpc.disturbance.DisturbanceObserver` is added to f_ext / τ_ext on every
stage and the reference thrusts and attitude are corrected for it (disturbance.py).
"""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from onboard.control.base import ControllerStatus, ControlOutput, ReferenceWindow
from onboard.control.nmpc.codegen import BuildResult, Progress
from onboard.control.nmpc.config import NmpcConfig
from onboard.control.nmpc.disturbance import DisturbanceObserver, add_estimate, correct_reference
from onboard.control.nmpc.problem import NPAR, NX, NmpcProblem
from onboard.control.nmpc.solver import RtiSolver, build_rti
from onboard.errors import ConfigError
from onboard.model import VehicleModel

log = logging.getLogger(__name__)


class NmpcController:
    """Gauss-Newton RTI NMPC with per-stage model parameters."""

    name = "nmpc"

    def __init__(self, config: NmpcConfig | None = None, vehicle: VehicleModel | None = None,
                 cache_dir: str | Path | None = None, progress: Progress | None = None):
        self.config = config or NmpcConfig()
        self.vehicle = vehicle or VehicleModel.default()
        self.problem = NmpcProblem(self.config, self.vehicle.spin_ccw)
        self.build: BuildResult = build_rti(self.problem, cache_dir, progress)
        self.solver = RtiSolver(self.problem, self.build.functions["rti_prep"])
        n = self.problem.N
        self._x_ref = np.zeros((n + 1, NX))
        self._u_lo, self._u_hi = self.config.thrust_min_n, self.config.thrust_max_n
        self._inject_remaining = 0
        self.observer = (DisturbanceObserver.from_config(self.config, self.vehicle)
                         if self.config.disturbance_observer else None)
        self.reset()

    # ------------------------------------------------------------------ API
    @property
    def control_period_s(self) -> float:
        """The period step() must be called at (the warm-start shift is built for it)."""
        return self.config.control_period_s

    def reset(self) -> None:
        self._initialised = False
        self._t_prev_s: float | None = None     # the time of the last step solved
        self._t_obs_s: float | None = None      # the stamp of the last state the observer took in
        self._prepared: tuple[float, ReferenceWindow] | None = None
        self._prepared_row: np.ndarray | None = None
        self._unobserved: tuple | None = None   # (t_s, state, params row, command) of a split feedback
        self._degraded_steps = 0
        self.status = ControllerStatus.OK
        if self.observer is not None:
            self.observer.reset()

    def inject_failure(self, n_steps: int = 1) -> None:
        """Fault injection: treat the next ``n_steps`` solves as failed."""
        self._inject_remaining = int(n_steps)

    @property
    def solution(self) -> tuple[np.ndarray, np.ndarray]:
        """Predicted (N+1, 13) states and (N, 4) thrusts of the last accepted solution."""
        return self.problem.split(self.solver.w_prev)

    def step(self, t_s: float, state: np.ndarray, ref: ReferenceWindow, stage_params: np.ndarray) -> ControlOutput:
        """One whole step on ``state`` (stamped ``t_s``): the observer takes this state in, then
        :meth:`prepare` and :meth:`feedback` run back to back."""
        self._check(ref, stage_params)
        self._observe(t_s, state, stage_params[0])
        self.prepare(t_s, ref, stage_params)
        return self.feedback(state, observe=False)

    def prepare(self, t_s: float, ref: ReferenceWindow, stage_params: np.ndarray) -> None:
        """The step's preparation, before its state is known: the reference and model of the
        step at ``t_s`` (with the disturbance estimate so far) packed, and the QP built at the
        previous solution shifted to ``t_s``. :meth:`feedback` then needs only the state.

        The RTI split of acados (preparation / feedback phase): the service's loop prepares
        the next step right after sending a command, so that a new state meets a ready QP."""
        pb, sol = self.problem, self.solver
        self._check(ref, stage_params)
        self._prepared = None
        if self._unobserved is not None:         # the last feedback's state, for the estimate used now
            t_obs, x_obs, row_obs, u_obs = self._unobserved
            self._unobserved = None
            self._observe(t_obs, x_obs, row_obs)
            self.observer.commanded(u_obs)
        self._prepared_row = stage_params[0]
        x_ref = self._x_ref
        x_ref[:, 0:3] = ref.pos_enu_m
        x_ref[:, 3:6] = ref.vel_enu_m_s
        x_ref[:, 6:10] = ref.quat_wxyz
        x_ref[:, 10:13] = ref.rate_flu_rad_s
        u_ref = ref.thrusts_n[:pb.N]
        obs = self.observer
        if obs is not None:
            stage_params = add_estimate(stage_params, obs.force_enu_n, obs.torque_flu_nm)
            x_ref[:, 6:10], u_ref = correct_reference(stage_params, ref.quat_wxyz, u_ref, obs.force_enu_n,
                                                      obs.torque_flu_nm, self.vehicle.spin_ccw,
                                                      self._u_lo, self._u_hi)
        # The warm start moves by the time between the steps (they follow the state stream, not
        # a fixed clock).
        shift_s = None if self._t_prev_s is None else t_s - self._t_prev_s
        pb.pack_params(sol.params, sol.params[:NX], stage_params, x_ref, u_ref, shift_s)
        if self._initialised:
            sol.prepare()                # else: the guess needs the state (feedback prepares)
        self._prepared = (float(t_s), ref)

    def feedback(self, state: np.ndarray, observe: bool = True) -> ControlOutput:
        """The prepared step (:meth:`prepare`) solved from ``state``. ``observe``: the
        disturbance observer takes this state in at the next :meth:`prepare` (the split loop:
        nothing of it between the state and the command); :meth:`step` feeds it before
        preparing instead."""
        if self._prepared is None:
            raise RuntimeError("NmpcController.feedback() without prepare()")
        pb, sol = self.problem, self.solver
        t_s, ref = self._prepared
        self._prepared = None
        self._t_prev_s = t_s
        x0 = np.array(state, dtype=float)
        if not self._initialised:
            self._warm_start(x0, ref)
            sol.params[:NX] = x0
            sol.prepare()
        elif x0[6:10] @ sol.w_prev[6:10] < 0:   # keep q in the hemisphere of the horizon
            x0[6:10] = -x0[6:10]
        ok = sol.feedback(x0)
        if self._inject_remaining > 0:
            self._inject_remaining -= 1
            ok = False
        if ok:
            np.copyto(sol.w_prev, sol.w)
            self._degraded_steps = 0
            status = ControllerStatus.OK
        else:
            np.copyto(sol.w_prev, sol.w_lin)     # the previous solution, shifted by one period
            self._degraded_steps += 1
            status = (ControllerStatus.DEGRADED if self._degraded_steps <= self.config.max_degraded_steps
                      else ControllerStatus.FAILED)
            if status is ControllerStatus.FAILED:
                self._initialised = False        # cold-start from the measured state next time
            if self._degraded_steps == 1 or status is ControllerStatus.FAILED:
                log.warning("NMPC solve failed at t=%.3f s (%d in a row): %s", t_s, self._degraded_steps, status.value)
        self.status = status
        w = sol.w_prev
        u0 = np.clip(w[pb.u_slice(0)], self._u_lo, self._u_hi)
        if not np.all(np.isfinite(u0)):          # cannot happen with a finite guess; belt and braces
            u0 = np.clip(np.nan_to_num(ref.thrusts_n[0]), self._u_lo, self._u_hi)
            status = ControllerStatus.FAILED
        obs = self.observer
        if obs is not None:
            if observe:                          # taken in at the next prepare(), off the state → command path
                self._unobserved = (t_s, np.array(state, dtype=float), self._prepared_row, u0)
            else:
                obs.commanded(u0)
        x1 = pb.x_slice(1)
        return ControlOutput(
            thrusts_n=u0,
            status=status,
            solve_ms=sol.solve_s * 1e3,
            feedback_ms=sol.feedback_s * 1e3,
            rate_cmd_flu_rad_s=w[x1.start + 10:x1.stop].copy(),   # predicted ω at t + dt_s
            collective_thrust_n=float(u0.sum()),
            info={"qp_iterations": sol.qp_iterations, "degraded_steps": self._degraded_steps,
                  **({"f_ext_hat_enu_n": obs.force_enu_n.copy(), "tau_ext_hat_flu_nm": obs.torque_flu_nm.copy()}
                     if obs is not None else {})},
        )

    # -------------------------------------------------------------- helpers
    def _observe(self, t_s: float, state: np.ndarray, params_row: np.ndarray) -> None:
        """The disturbance observer takes in ``state`` (stamped ``t_s``), over the time since the
        state it took in before."""
        obs = self.observer
        if obs is None:
            return
        dt = None if self._t_obs_s is None else t_s - self._t_obs_s
        self._t_obs_s = float(t_s)
        obs.update(state, params_row, dt)

    def _warm_start(self, x0: np.ndarray, ref: ReferenceWindow) -> None:
        """Initial guess: the measured state held over the horizon, reference thrusts."""
        n = self.problem.N
        us = np.clip(ref.thrusts_n[:n], self._u_lo, self._u_hi)
        self.solver.w_prev[:] = self.problem.join(np.tile(x0, (n + 1, 1)), us)
        self._initialised = True

    def _check(self, ref: ReferenceWindow, stage_params: np.ndarray) -> None:
        n = self.problem.N
        if ref.horizon != n or abs(ref.dt_s - self.config.dt_s) > 1e-9:
            raise ConfigError(f"reference window has N={ref.horizon}, dt={ref.dt_s} s; "
                              f"the NMPC needs N={n}, dt={self.config.dt_s} s")
        if stage_params.shape != (n + 1, NPAR):
            raise ConfigError(f"stage_params must be ({n + 1}, {NPAR}), got {stage_params.shape}")
