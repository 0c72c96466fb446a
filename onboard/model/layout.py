"""Layout of the per-stage parameter vector shared by the dynamics, the NMPC and the plant.

All entries are SI, body FLU axes about the geometric centre unless noted:

| index | name | meaning |
|---|---|---|
| 0 | mass_kg | total mass including any grasped payload |
| 1-6 | j_xx, j_yy, j_zz, j_xy, j_xz, j_yz | inertia about the COG, kg·m² |
| 7-9 | cog_x_m, cog_y_m, cog_z_m | COG position |
| 10-17 | m1_x_m, m1_y_m … m4_x_m, m4_y_m | rotor axis positions |
| 18 | kappa_m | k_c / k_t, yaw torque per newton of thrust |
| 19-21 | drag_x/y/z_n_s_per_m | body-frame linear rotor drag |
| 22-24 | f_ext_x/y/z_n | external force, world ENU |
| 25-27 | tau_ext_x/y/z_nm | external torque, body FLU |
"""
from __future__ import annotations

PARAM_NAMES: tuple[str, ...] = (
    "mass_kg",
    "j_xx", "j_yy", "j_zz", "j_xy", "j_xz", "j_yz",
    "cog_x_m", "cog_y_m", "cog_z_m",
    "m1_x_m", "m1_y_m", "m2_x_m", "m2_y_m", "m3_x_m", "m3_y_m", "m4_x_m", "m4_y_m",
    "kappa_m",
    "drag_x_n_s_per_m", "drag_y_n_s_per_m", "drag_z_n_s_per_m",
    "f_ext_x_n", "f_ext_y_n", "f_ext_z_n",
    "tau_ext_x_nm", "tau_ext_y_nm", "tau_ext_z_nm",
)
N_PARAMS = len(PARAM_NAMES)
IDX = {name: i for i, name in enumerate(PARAM_NAMES)}
SL_MASS = slice(0, 1)
SL_INERTIA = slice(1, 7)
SL_COG = slice(7, 10)
SL_MOTOR_XY = slice(10, 18)
SL_KAPPA = slice(18, 19)
SL_DRAG = slice(19, 22)
SL_F_EXT = slice(22, 25)
SL_TAU_EXT = slice(25, 28)

STATE_NAMES: tuple[str, ...] = (
    "pos_x_m", "pos_y_m", "pos_z_m",          # world ENU
    "vel_x_m_s", "vel_y_m_s", "vel_z_m_s",    # world ENU
    "q_w", "q_x", "q_y", "q_z",               # body FLU -> world ENU
    "rate_x_rad_s", "rate_y_rad_s", "rate_z_rad_s",  # body FLU
)
N_STATES = len(STATE_NAMES)
N_INPUTS = 4  # rotor thrusts, N
