"""Delay compensation: the controller solves for the state at the time its command acts.

A state estimate is already old when the controller gets it, and the command it computes acts
later still: computed, sent (state timestamp → command sent, measured), then through the
autopilot and the ESCs (``actuation_delay_s``, configured). Like PX4's EKF2 output predictor,
which carries the delayed-horizon estimate to the present with the inputs applied since, the
:class:`DelayCompensator` integrates the state estimate forward over that whole latency with the
controller's own model (the RK4 of :mod:`onboard.model.dynamics`, the one definition of the
dynamics) and the commands already sent, each taking effect ``actuation_delay_s`` after it was
sent and passing through the first-order motor lag. The controller then solves from the
predicted state, against the reference at the same (later) time.

The split: the compensator is pure (no clock, no threads, no I/O; the caller passes every time),
and :class:`DelayCompensatedController` wraps any controller of the
:class:`~onboard.control.base.Controller` contract with it, so the onboard service's loop and
the in-process benches (which fly the controllers without the service) use the same code.

Use::

    comp = DelayCompensator(model, actuation_delay_s=0.004, send_latency_s=0.001)
    ctrl = DelayCompensatedController(make_controller("nmpc", model), comp)
    out = ctrl.step(t_state_s, state, ref, params)   # ref sampled at t_state_s (shifted here)
    # or, in a step that starts after its state arrived (ref sampled at t_now_s):
    out = ctrl.step_at(t_state_s, t_now_s, state, ref, params)
    ...send out...
    comp.mark_sent(t_sent_s)                         # optional: measured send time (service loop)

The latency predicted over is measured where it can be: (step start − state stamp) +
``send_latency_s`` (step start → command sent) + ``actuation_delay_s``. Without
:meth:`DelayCompensator.mark_sent` (a batch simulator, where computing takes no simulated time)
``send_latency_s`` stays as configured; with it, it is learnt (a low-pass of the measured step
start → sent times) and the recorded command moves to its real send time. Several wrappers may share one compensator (NMPC and its fallback: the
command history is the vehicle's, not a controller's).

Times are seconds on one clock of the caller's choosing (monotonic in the service, simulated time
in the benches); states are (13,) [pos_enu_m, vel_enu_m_s, quat_wxyz, rate_flu_rad_s].
"""
from __future__ import annotations

import math
from collections import deque

import casadi as ca
import numpy as np

from onboard.control.base import ControllerStatus, ControlOutput, ReferenceWindow
from onboard.control.kernels import MAX_ROWS, Kernel, kernel, on_warm_up
from onboard.model import VehicleModel, layout
from onboard.model.dynamics import rk4_variable_step_function

_MAX_SUBSTEP_S = 0.0025      # RK4 substep of the prediction (the plant itself steps at 2 ms)


class DelayCompensator:
    """Predicts a state estimate forward over the measured + configured latency.

    ``actuation_delay_s``: command sent → it acts (autopilot, ESCs), configured.
    ``send_latency_s``: the initial estimate of state timestamp → command sent (learnt from
    :meth:`mark_sent` when the caller reports send times).
    ``motor_time_constant_s``: first-order lag of the rotor thrusts (default: the model's rotor).
    ``max_horizon_s``: the prediction never spans more than this (a stale state is the
    supervisor's business, not something to extrapolate over).
    """

    def __init__(self, model: VehicleModel, *, actuation_delay_s: float = 0.0, send_latency_s: float = 0.0,
                 motor_time_constant_s: float | None = None, max_horizon_s: float = 0.05,
                 latency_filter: float = 0.05, history: int = 64):
        for name, value in (("actuation_delay_s", actuation_delay_s), ("send_latency_s", send_latency_s),
                            ("max_horizon_s", max_horizon_s)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        if not 0 < latency_filter <= 1:
            raise ValueError(f"latency_filter must be in (0, 1], got {latency_filter!r}")
        self.actuation_delay_s = float(actuation_delay_s)
        self.send_latency_s = float(send_latency_s)
        self.max_horizon_s = float(max_horizon_s)
        tau = model.config.rotor.time_constant_s if motor_time_constant_s is None else motor_time_constant_s
        self.motor_time_constant_s = max(0.0, float(tau))
        self._latency_filter = float(latency_filter)
        self._history_len = int(history)
        # One RK4 step with the step length as an input, evaluated through a zero-copy buffer.
        fn = rk4_variable_step_function("delay_rk4", model.spin_ccw)
        self._x = np.zeros(layout.N_STATES)
        self._u = np.zeros(layout.N_INPUTS)
        self._p = np.zeros(layout.N_PARAMS)
        self._h = np.zeros(1)
        self._out = np.zeros(layout.N_STATES)
        self._fn = fn              # the buffer does not keep its Function alive
        self._buf, self._eval = fn.buffer()
        for i, arr in enumerate((self._x, self._u, self._p, self._h)):
            self._buf.set_arg(i, memoryview(arr))
        self._buf.set_res(0, memoryview(self._out))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the commands (e.g. on the ground, when nothing was flown)."""
        self._cmds: deque[tuple[float, np.ndarray]] = deque(maxlen=self._history_len)  # (t_sent_s, thrusts_n)
        self._t_start_last: float | None = None
        self._anchor_t: float | None = None        # the motor-lag state u_eff is known at this time
        self._anchor_u: list[float] | None = None   # plain floats: 4 values, numpy calls cost more
        self.last_horizon_s = 0.0
        self.predictions = 0

    @property
    def latency_s(self) -> float:
        """Step start → command acts: the learnt send latency plus the actuation delay."""
        return self.send_latency_s + self.actuation_delay_s

    def apply_time(self, t_state_s: float, t_now_s: float | None = None) -> float:
        """When a command computed from a state stamped ``t_state_s``, in a step that starts at
        ``t_now_s`` (default: at the state's stamp), acts; never more than ``max_horizon_s``
        after the state."""
        start = t_state_s if t_now_s is None else max(t_state_s, t_now_s)
        return min(start + self.latency_s, t_state_s + self.max_horizon_s)

    def record_command(self, t_sent_s: float, thrusts_n: np.ndarray) -> None:
        """A command sent at ``t_sent_s`` (it acts ``actuation_delay_s`` later)."""
        if self._cmds and t_sent_s < self._cmds[-1][0]:
            t_sent_s = self._cmds[-1][0]          # never out of order
        self._cmds.append((float(t_sent_s), np.array(thrusts_n, dtype=float)))

    def mark_sent(self, t_sent_s: float) -> None:
        """The newest command really went out at ``t_sent_s``: move it there and learn the
        step start → sent latency (the step's own computing time) from it."""
        if not self._cmds:
            return
        _, u = self._cmds[-1]
        self._cmds[-1] = (float(t_sent_s), u)
        if self._t_start_last is not None:
            sample = min(max(t_sent_s - self._t_start_last, 0.0), self.max_horizon_s)
            self.send_latency_s += self._latency_filter * (sample - self.send_latency_s)

    # --------------------------------------------------------------- predict
    def predict(self, state: np.ndarray, t_state_s: float, t_target_s: float, params_row: np.ndarray,
                t_now_s: float | None = None) -> np.ndarray:
        """``state`` (stamped ``t_state_s``) integrated to ``t_target_s`` with the model at
        ``params_row`` (one row of stage parameters: mass, inertia, drag, f_ext, ...).
        ``t_now_s``: when this step started (for :meth:`mark_sent`; default the state's stamp).

        Returns a new array; the input unchanged when no command is known yet (nothing to
        integrate with) or when ``t_target_s <= t_state_s``."""
        self._t_start_last = float(t_state_s if t_now_s is None else max(t_now_s, t_state_s))
        horizon = min(t_target_s - t_state_s, self.max_horizon_s)
        x = np.array(state, dtype=float)
        self.last_horizon_s = 0.0
        if horizon <= 0 or not self._cmds or not np.isfinite(x).all():
            return x
        t_end = t_state_s + horizon
        d = self.actuation_delay_s
        cmds = self._cmds
        self._advance_anchor(t_state_s)       # the thrusts at the state's time, incrementally
        u_eff = list(self._anchor_u)
        i = 0
        n = len(cmds)
        np.copyto(self._p, params_row)
        np.copyto(self._x, x)
        t = t_state_s
        while t < t_end - 1e-9:
            t_next_cmd = cmds[i + 1][0] + d if i + 1 < n else math.inf
            if t_next_cmd <= t:            # acted already (a state older than the anchor)
                i += 1
                continue
            h = min(_MAX_SUBSTEP_S, t_end - t, t_next_cmd - t)
            u_cmd = cmds[i][1].tolist()
            # Mean thrust of the first-order lag over the substep (exact for the held command).
            tau = self.motor_time_constant_s
            if tau > 0:
                a = math.exp(-h / tau)
                mean_frac = 1.0 - tau / h * (1.0 - a) if h > 0 else 0.0
                self._u[:] = [e + mean_frac * (c - e) for e, c in zip(u_eff, u_cmd)]
                u_eff = [e + (1.0 - a) * (c - e) for e, c in zip(u_eff, u_cmd)]
            else:
                self._u[:] = u_cmd
                u_eff = u_cmd
            self._h[0] = h
            self._eval()
            np.copyto(self._x, self._out)
            t += h
            if t >= t_next_cmd - 1e-12:
                i += 1
        self.last_horizon_s = horizon
        self.predictions += 1
        return self._x.copy()

    def _advance_anchor(self, t_s: float) -> None:
        """Carry the motor-lag state forward to ``t_s`` over the commands that acted meanwhile,
        forgetting those that no longer act (so a prediction walks only the last few)."""
        cmds, d = self._cmds, self.actuation_delay_s
        if self._anchor_t is None:
            self._anchor_t = cmds[0][0] + d           # the motors start where the first command asks
            self._anchor_u = cmds[0][1].tolist()
        if t_s <= self._anchor_t:
            return
        while len(cmds) > 1 and cmds[1][0] + d <= t_s:
            self._anchor_u = self._lag(self._anchor_u, cmds[0][1], cmds[1][0] + d - self._anchor_t)
            self._anchor_t = max(self._anchor_t, cmds[1][0] + d)
            cmds.popleft()
        self._anchor_u = self._lag(self._anchor_u, cmds[0][1], t_s - self._anchor_t)
        self._anchor_t = t_s

    def _lag(self, u_eff: list[float], u_cmd: np.ndarray, dt_s: float) -> list[float]:
        """u_eff after ``dt_s`` of the first-order lag towards ``u_cmd``."""
        if dt_s <= 0:
            return u_eff
        tau = self.motor_time_constant_s
        a = math.exp(-dt_s / tau) if tau > 0 else 0.0
        return [e + (1.0 - a) * (c - e) for e, c in zip(u_eff, u_cmd.tolist())]


def shift_reference(ref: ReferenceWindow, delta_s: float) -> ReferenceWindow:
    """The reference window ``delta_s`` later, ``delta_s`` clipped to [0, ref.dt_s]: position,
    velocity and acceleration by cubic Hermite interpolation between rows (each with its
    derivative), the rest linearly (yaw along the shorter arc between rows, quaternions
    renormalised); the last row held. A CasADi kernel (onboard/control/kernels.py); the
    reference form is :func:`shift_reference_numpy`."""
    h = ref.dt_s
    a = min(max(delta_s / h, 0.0), 1.0) if h > 0 else 0.0
    if a == 0.0:
        return ref
    m = ref.pos_enu_m.shape[0]
    if not 2 <= m <= MAX_ROWS:
        return shift_reference_numpy(ref, delta_s)
    h00, h10, h01, h11 = 2 * a**3 - 3 * a**2 + 1, a**3 - 2 * a**2 + a, -2 * a**3 + 3 * a**2, a**3 - a**2
    pos, vel, acc, jerk, yaw, quat, rate, thrusts, size = _shift_kernel(m)(
        ref.pos_enu_m, ref.vel_enu_m_s, ref.acc_enu_m_s2, ref.jerk_enu_m_s3, ref.yaw_rad, ref.quat_wxyz,
        ref.rate_flu_rad_s, ref.thrusts_n, ref.size_m, a, h00, h10 * h, h01, h11 * h)
    return ReferenceWindow(dt_s=h, pos_enu_m=pos.copy(), vel_enu_m_s=vel.copy(), acc_enu_m_s2=acc.copy(),
                           jerk_enu_m_s3=jerk.copy(), yaw_rad=yaw.copy(), quat_wxyz=quat.copy(),
                           rate_flu_rad_s=rate.copy(), thrusts_n=thrusts.copy(), size_m=size.copy())


def _shift_kernel(m: int) -> Kernel:
    """shift_reference_numpy's arithmetic over m rows; inputs are (c, m) matrices (rows as columns)."""
    def build():
        widths = (3, 3, 3, 3, 1, 4, 3, 4, 1)
        x = [ca.SX.sym(name, c, m) for name, c in zip(("pos", "vel", "acc", "jerk", "yaw", "quat", "rate",
                                                          "thrusts", "size"), widths)]
        a, h00, h10h, h01, h11h = (ca.SX.sym(name) for name in ("a", "h00", "h10h", "h01", "h11h"))

        def lin(arr):
            return ca.horzcat(arr[:, :-1] + a * (arr[:, 1:] - arr[:, :-1]), arr[:, -1])

        def hermite(arr, deriv):
            inner = h00 * arr[:, :-1] + h10h * deriv[:, :-1] + h01 * arr[:, 1:] + h11h * deriv[:, 1:]
            return ca.horzcat(inner, arr[:, -1])

        pos, vel, acc, jerk, yaw, quat, rate, thrusts, size = x
        q = lin(quat)
        norm = ca.sqrt(q[0, :] * q[0, :] + q[1, :] * q[1, :] + q[2, :] * q[2, :] + q[3, :] * q[3, :])
        q = q / ca.repmat(norm, 4, 1)
        # the step between rows wrapped to [−π, π) as numpy's % does: fmod, then + 2π if negative
        rem = ca.fmod(yaw[:, 1:] - yaw[:, :-1] + math.pi, 2 * math.pi)
        step = ca.if_else(rem < 0, rem + 2 * math.pi, rem) - math.pi
        yaw_out = ca.horzcat(yaw[:, :-1] + a * step, yaw[:, -1])
        outs = [hermite(pos, vel), hermite(vel, acc), hermite(acc, jerk), lin(jerk), yaw_out, q, lin(rate),
                lin(thrusts), lin(size)]
        fn = ca.Function("shift_reference", x + [a, h00, h10h, h01, h11h], outs)
        shapes = [(m, c) if c > 1 else (m,) for c in widths]
        return fn, shapes + [()] * 5, shapes
    return kernel(("shift_reference", m), build)


on_warm_up(_shift_kernel)


def shift_reference_numpy(ref: ReferenceWindow, delta_s: float) -> ReferenceWindow:
    """Reference form of :func:`shift_reference` (numpy)."""
    h = ref.dt_s
    a = min(max(delta_s / h, 0.0), 1.0) if h > 0 else 0.0
    if a == 0.0:
        return ref
    h00, h10, h01, h11 = 2 * a**3 - 3 * a**2 + 1, a**3 - 2 * a**2 + a, -2 * a**3 + 3 * a**2, a**3 - a**2

    def lin(arr: np.ndarray) -> np.ndarray:
        out = arr.copy()
        out[:-1] += a * (arr[1:] - arr[:-1])
        return out

    def hermite(arr: np.ndarray, deriv: np.ndarray) -> np.ndarray:
        out = arr.copy()
        out[:-1] = h00 * arr[:-1] + h10 * h * deriv[:-1] + h01 * arr[1:] + h11 * h * deriv[1:]
        return out

    yaw = ref.yaw_rad.copy()                  # along the shorter arc between rows (no np.unwrap: 50 µs)
    step = ref.yaw_rad[1:] - ref.yaw_rad[:-1]
    yaw[:-1] += a * ((step + math.pi) % (2 * math.pi) - math.pi)
    quat = lin(ref.quat_wxyz)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return ReferenceWindow(dt_s=h, pos_enu_m=hermite(ref.pos_enu_m, ref.vel_enu_m_s),
                           vel_enu_m_s=hermite(ref.vel_enu_m_s, ref.acc_enu_m_s2),
                           acc_enu_m_s2=hermite(ref.acc_enu_m_s2, ref.jerk_enu_m_s3),
                           jerk_enu_m_s3=lin(ref.jerk_enu_m_s3), yaw_rad=yaw,
                           quat_wxyz=quat, rate_flu_rad_s=lin(ref.rate_flu_rad_s), thrusts_n=lin(ref.thrusts_n),
                           size_m=lin(ref.size_m))


class DelayCompensatedController:
    """Any controller, fed the state predicted to when its command acts.

    ``step(t_s, state, ref, params)``: ``t_s`` is the state's timestamp and ``ref`` the reference
    sampled at ``t_s``. :meth:`step_at` is the same for a step that starts later than its state
    (the service's loop: ``ref`` sampled at ``t_now_s``). The state is predicted to
    :meth:`DelayCompensator.apply_time` and the reference shifted to it (``shift_reference=False``
    when the caller samples the reference at the apply time itself). The inner controller's
    disturbance estimate, if it has one (``observer.force_enu_n`` / ``torque_flu_nm``), is part of
    the prediction model. The inner controller is called with the apply time as its ``t_s``. The
    output is recorded as sent ``send_latency_s`` after the step's start (see
    :meth:`DelayCompensator.mark_sent`), unless it FAILED (the caller sends its fallback's). ``enabled = False`` passes everything through untouched
    (and still records the commands).
    """

    def __init__(self, inner, compensator: DelayCompensator, *, shift_reference: bool = True, enabled: bool = True):
        self.inner = inner
        self.compensator = compensator
        self.shift_reference = shift_reference
        self.enabled = enabled
        self.name = inner.name
        self._plan: tuple | None = None       # (t_now_s, t_apply_s, ref, stage_params) of prepare_at

    def __getattr__(self, name):          # inject_failure, solution, observer, ... of the inner one
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def reset(self) -> None:
        self.inner.reset()
        self.compensator.reset()
        self._plan = None

    def step(self, t_s: float, state: np.ndarray, ref: ReferenceWindow, stage_params: np.ndarray) -> ControlOutput:
        return self.step_at(t_s, t_s, state, ref, stage_params)

    def step_at(self, t_state_s: float, t_now_s: float, state: np.ndarray, ref: ReferenceWindow,
                stage_params: np.ndarray) -> ControlOutput:
        comp = self.compensator
        t_now_s = max(t_now_s, t_state_s)
        if self.enabled:
            t_apply = comp.apply_time(t_state_s, t_now_s)
            state = comp.predict(state, t_state_s, t_apply, self._model_row(stage_params), t_now_s)
            if self.shift_reference:
                ref = shift_reference(ref, t_apply - t_now_s)
            t_step = t_apply
        else:
            t_step = t_now_s
        out = self.inner.step(t_step, state, ref, stage_params)
        self._record(t_now_s, out)
        return out

    # ------------------------------------------------------- the split step
    def prepare_at(self, t_now_s: float, ref: ReferenceWindow, stage_params: np.ndarray) -> None:
        """Prepare the step expected to start at ``t_now_s`` (``ref`` sampled then), before its
        state is known: the command will act at the apply time of a step starting then, and the
        inner controller prepares for that time (its :meth:`prepare`, if it has one; a
        controller without one just steps in :meth:`feedback_at`)."""
        comp = self.compensator
        t_apply = comp.apply_time(t_now_s, t_now_s) if self.enabled else t_now_s
        if self.enabled and self.shift_reference:
            ref = shift_reference(ref, t_apply - t_now_s)
        self._plan = (float(t_now_s), t_apply, ref, stage_params)
        prepare = getattr(self.inner, "prepare", None)
        if prepare is not None:
            prepare(t_apply, ref, stage_params)

    @property
    def prepared_for_s(self) -> float | None:
        """The step start :meth:`prepare_at` prepared for (None: nothing prepared)."""
        return None if self._plan is None else self._plan[0]

    def feedback_at(self, t_state_s: float, t_now_s: float, state: np.ndarray) -> ControlOutput:
        """The prepared step (:meth:`prepare_at`), on ``state`` stamped ``t_state_s``, in a step
        that started at ``t_now_s``: the state is predicted to the apply time prepared for (a
        state that came early is predicted further), and the inner controller solves from it."""
        if self._plan is None:
            raise RuntimeError("feedback_at() without prepare_at()")
        _, t_apply, ref, stage_params = self._plan
        self._plan = None
        comp = self.compensator
        if self.enabled:
            state = comp.predict(state, t_state_s, t_apply, self._model_row(stage_params), t_now_s)
        feedback = getattr(self.inner, "feedback", None)
        out = feedback(state) if feedback is not None else self.inner.step(t_apply, state, ref, stage_params)
        self._record(t_now_s, out)
        return out

    def _model_row(self, stage_params: np.ndarray) -> np.ndarray:
        """Stage 0's model with the inner controller's disturbance estimate, if it has one."""
        row = stage_params[0]
        obs = getattr(self.inner, "observer", None)
        if obs is not None and getattr(obs, "force_enu_n", None) is not None:
            row = row.copy()
            row[layout.SL_F_EXT] += obs.force_enu_n
            row[layout.SL_TAU_EXT] += obs.torque_flu_nm
        return row

    def _record(self, t_now_s: float, out: ControlOutput) -> None:
        if out.status is not ControllerStatus.FAILED and np.all(np.isfinite(out.thrusts_n)):
            self.compensator.record_command(t_now_s + self.compensator.send_latency_s, out.thrusts_n)  # a failed one is never sent
