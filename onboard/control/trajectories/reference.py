"""Build the :class:`~onboard.control.base.ReferenceWindow` (and the matching stage parameters)
from a trajectory, a size profile and the vehicle model. Called at 100 Hz by the NMPC, the
baselines, the closed-loop simulator and the onboard service."""
from __future__ import annotations

import numpy as np

from onboard.control.base import ReferenceWindow
from onboard.control.kernels import warm_up
from onboard.control.trajectories.flatness import flat_state, rotor_thrusts
from onboard.control.trajectories.size_profiles import SizeProfile
from onboard.control.trajectories.template import Trajectory
from onboard.model import layout
from onboard.model.allocation import spin_signs
from onboard.model.vehicle import Payload, VehicleModel


class ReferenceBuilder:
    """Samples ``trajectory`` and ``size_profile`` every ``dt_s`` over ``horizon`` stages.

    The size polynomial of the model (exact in L) is computed once per payload; the flatness and
    the allocation run as CasADi kernels (onboard/control/kernels.py).
    """

    def __init__(self, model: VehicleModel, trajectory: Trajectory, size_profile: SizeProfile,
                 horizon: int = 20, dt_s: float = 0.05, payload: Payload | None = None,
                 use_drag: bool = True):
        self.model = model
        self.trajectory = trajectory
        self.size_profile = size_profile
        self.horizon = int(horizon)
        self.dt_s = float(dt_s)
        self.use_drag = use_drag
        self._offsets = np.arange(self.horizon + 1) * self.dt_s
        self._spin = spin_signs(model.spin_ccw)
        rotor = model.config.rotor
        self._limits = (rotor.thrust_min_n, rotor.thrust_max_n)
        self.f_ext_enu_n = np.zeros(3)
        self.tau_ext_flu_nm = np.zeros(3)
        self.set_payload(payload)
        warm_up(self.horizon + 1)         # the kernels built now, not in the first control step

    def set_payload(self, payload: Payload | None) -> None:
        """Grasp or release: new mass properties from the next window on."""
        self.payload = payload
        self._coeffs = self.model.param_polynomial(payload)

    def stage_params(self, sizes_m: np.ndarray) -> np.ndarray:
        p = self.model.stage_vectors(sizes_m, coeffs=self._coeffs)
        p[:, layout.SL_F_EXT] = self.f_ext_enu_n
        p[:, layout.SL_TAU_EXT] = self.tau_ext_flu_nm
        return p

    def build(self, t_s: float, size_now_m: float | None = None) -> tuple[ReferenceWindow, np.ndarray]:
        """(window, stage_params) at time ``t_s``. ``size_now_m`` (measured) replaces row 0's
        planned size in the stage parameters, as the architecture asks."""
        times = t_s + self._offsets
        flat = self.trajectory.sample(times)
        sizes = self.size_profile.sample(times)
        model_sizes = sizes if size_now_m is None else np.concatenate([[size_now_m], sizes[1:]])
        params = self.stage_params(model_sizes)
        st = flat_state(flat, params, self.use_drag)
        thrusts = rotor_thrusts(params, st.thrust_n, st.torque_flu_nm, self._spin, *self._limits)
        window = ReferenceWindow(
            dt_s=self.dt_s,
            pos_enu_m=flat.pos_enu_m,
            vel_enu_m_s=flat.vel_enu_m_s,
            acc_enu_m_s2=flat.acc_enu_m_s2,
            jerk_enu_m_s3=flat.jerk_enu_m_s3,
            yaw_rad=flat.yaw_rad,
            quat_wxyz=st.quat_wxyz,
            rate_flu_rad_s=st.rate_flu_rad_s,
            thrusts_n=thrusts,
            size_m=sizes,
        )
        return window, params
