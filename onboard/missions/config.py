"""The mission executor's tunables: ``[executor]`` of the service config (units in the names).

``servo`` is not a key of ``[executor]``: the service fills it from ``[control].servo_sigma_s`` /
``servo_max_rate_m_s`` so that the planner, the contact detector and the NMPC's prediction use
the same servo model (defaults: onboard/servo/model.py). ``estimator`` is ``[executor.estimator]``.
"""
from __future__ import annotations

from dataclasses import dataclass

from onboard.missions.payload_estimator import EstimatorConfig
from onboard.missions.planning import ServoPlanModel


@dataclass(frozen=True)
class ExecutorConfig:
    pos_tol_m: float = 0.10            # a segment ends when its reference has ended and we are this close
    overtime_s: float = 8.0            # beyond its planned duration a segment fails
    a_max_m_s2: float = 2.0
    brake_a_m_s2: float = 4.0          # abort: deceleration peak
    servo: ServoPlanModel = ServoPlanModel()
    size_tol_m: float = 0.003
    ground_z_m: float = 0.0
    land_below_m: float = 0.10         # the landing reference ends this far below the ground
    land_settle_s: float = 0.3         # on the ground this long = landed
    # the descent reference waits while the vehicle is this far from it (at most overtime_s in
    # all): in HIL with the sim behind real time the vehicle, chasing a reference already on the
    # ground, touched down at 0.89 m/s
    land_max_lag_m: float = 0.15
    gap_ready_m: float = 0.35          # pass size reached this far before the plane (>= 0.3 m)
    gap_cruise_half_m: float = 0.45    # constant speed within this distance of the plane
    gap_max_acc_m_s2: float = 3.5
    # the commit-point check (programs/gap.py): measured size against the servo model's prediction
    # at the measurement's own time; only telemetry this fresh counts, taken in the window before
    # the commit point (older than that at the commit point: brake, the size is not known)
    gap_size_check_tol_m: float = 0.015
    gap_size_max_age_s: float = 0.10
    gap_size_check_window_s: float = 0.20
    vehicle_half_height_m: float = 0.04
    grasp_clear_m: float = 0.12        # ring top below the object's bottom on the approach
    grasp_min_approach_z_m: float = 0.30  # approach from above when below-approach is lower
    grasp_tol_m: float = 0.03
    grasp_rise_speed_m_s: float = 0.2
    # the rise to the object waits (its clock stands still) while the vehicle is this far off the
    # object's vertical axis (the express box leaves 52 mm per side in the L ring), at most
    # grasp_align_max_pause_s in all, then the grasp fails (brake and hold)
    grasp_align_pause_m: float = 0.04
    grasp_align_max_pause_s: float = 5.0
    grasp_settle_s: float = 1.0        # hover at the grasp point before contracting
    grasp_squeeze_m: float = 0.03      # L_ref this far below the contact size
    grasp_hold_s: float = 1.5
    contact_stall_frac: float = 0.25   # measured rate below this fraction of the servo model's
    contact_min_error_m: float = 0.012
    contact_confirm_s: float = 0.05
    # the board's STATE comes at 50 Hz: older than 2.5 periods, the size is not known to have stalled
    contact_max_telemetry_age_s: float = 0.05
    estimate_timeout_s: float = 3.0
    estimate_interim_s: float = 0.10   # then fly with the running estimate until it converges
    release_margin_m: float = 0.008
    release_settle_s: float = 0.6      # hover before opening the ring
    thrust_settle_frac: float = 0.05
    thrust_settle_s: float = 0.4
    release_timeout_s: float = 4.0
    figure8_morph_period_s: float = 6.0
    estimator: EstimatorConfig = EstimatorConfig()
