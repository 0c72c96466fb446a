"""The realistic truth plant: the simulator's own physics, independent of the controller's model.

Nothing here imports onboard.model: the nominal values come from the sim's vehicle description
(sim/truth_vehicle.toml, each with its source) as the profile gives it, and the truth of one
flight is drawn per seed around them (:class:`Truth`). The ``ideal`` profile flies this same
physics with the realism switched off (sim/profiles/ideal.toml). State x = [pos_enu_m, vel_enu_m_s, quat_wxyz (body FLU →
world ENU), rate_flu_rad_s] plus the four rotor speeds (rad/s).

- Rotors (``rotor.lag = "speed"``): first-order speed states, faster up than down (tau_up < tau_down); thrust
  k_t,j Ω_j² with a per-motor k_t spread, along a tilted axis; the command is a rotor speed
  (thrust → speed with the NOMINAL k_t, quantised to the ESC protocol's steps); the achievable
  speed falls with the loaded battery voltage: t_max ∝ V^1.694 (Fast-Drone-250's fitted model).
  With ``rotor.lag = "thrust"`` (the ideal profile) each thrust follows one first-order lag.
- Aerodynamics as RotorPy (Folk et al.) models them, per rotor at the local airspeed
  v_j = v_B + ω × r_j (r_j: the prop disc, where the rotor's forces act, 47 mm under the COG):
  rotor drag H_j = −Ω_j diag(k_d, k_d, k_z) v_j (the z term is the induced inflow), translational
  lift k_h (v_jx² + v_jy²), flapping moment −k_flap Ω_j (v_j × e_z);
  quadratic frame drag −|v_B| C_D v_B; a thrust loss at S size that grows as the gaps close
  (blocked inflow); ground effect 1/(1 − (R/4z)²) per rotor (Cheeseman-Bennett, z ≥ R/2);
  a linear body drag −D v_B (the ideal profile's only drag).
- Rigid body: ω̇ = J⁻¹(τ − ω × Jω − J̇ω), J̇ = dJ/dL · L̇ while the size changes (the J̇ω
  term with ``[rigid_body] inertia_rate_torque``; the ideal profile leaves it out, as the model does).
  (The COG moves by < 1 cm over a full morph; the momentum of that motion is neglected.)

:class:`sim.plant.Plant` is this plant with the ideal profile; the closed-loop simulator, the
HIL vehicle and the world use either profile through :func:`sim.profile.make_plant`.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from onboard.frames import rotmat_from_quat  # pure math (one home); the physics here is the sim's own
from sim.plant_types import GRAVITY_M_S2, GroundContact, Mismatch, PlantConfig, PlantState
from sim.profile import PlantProfile
from sim.truth_vehicle import CORNER_SIGNS, inertia_matrix, mass_properties_at

E_Z = np.array([0.0, 0.0, 1.0])


def quat_rate(q: np.ndarray, w: np.ndarray) -> np.ndarray:
    """q̇ = ½ q ⊗ (0, ω)."""
    qw, qx, qy, qz = q
    wx, wy, wz = w
    return 0.5 * np.array([
        -qx * wx - qy * wy - qz * wz,
        qw * wx + qy * wz - qz * wy,
        qw * wy - qx * wz + qz * wx,
        qw * wz + qx * wy - qy * wx,
    ])


def _scaled(j: np.ndarray, axis_scale: np.ndarray) -> np.ndarray:
    """Scale the principal moments per axis; products of inertia by the geometric mean."""
    s = np.sqrt(np.outer(axis_scale, axis_scale))
    return j * s


@dataclass(frozen=True)
class Truth:
    """The truth of one flight: nominal values perturbed by one seed's draw.

    Inertia per axis at S and L are scaled independently (so the size-dependence has a different
    shape from the nominal one), the middle size by their mean; J(L) is the quadratic through S,
    (S+L)/2 and L (parts ride on their corners, positions affine in L); the COG offset is drawn at
    S and at L and interpolated linearly in L.
    """

    mass_kg: float
    inertia_s: np.ndarray        # (3, 3) at S, about the COG
    inertia_l: np.ndarray        # (3, 3) at L
    cog_s_m: np.ndarray
    cog_l_m: np.ndarray
    motor_offset_m: np.ndarray   # (4, 3) position error of each hub
    thrust_axes: np.ndarray      # (4, 3) unit thrust axes (tilted), body FLU
    k_t: np.ndarray              # (4,) N/(rad/s)²
    seed: int | None
    inertia_m: np.ndarray | None = None   # (3, 3) at (S+L)/2 (J quadratic in L), or None

    @classmethod
    def draw(cls, profile: PlantProfile, seed: int | None) -> "Truth":
        b, u = profile.body, profile.uncertainty
        jl, js = inertia_matrix(b.inertia_l_kg_m2), inertia_matrix(b.inertia_s_kg_m2)
        jm = None if b.inertia_m_kg_m2 is None else inertia_matrix(b.inertia_m_kg_m2)
        cl, cs = np.asarray(b.cog_l_m, float), np.asarray(b.cog_s_m, float)
        k_t = np.full(4, profile.rotor.k_t_n_per_rad_s2)
        axes = np.tile(E_Z, (4, 1))
        if seed is None:      # the nominal vehicle
            return cls(b.mass_kg, js, jl, cs, cl, np.zeros((4, 3)), axes, k_t, None, jm)
        rng = np.random.default_rng([20261218, int(seed)])
        m = b.mass_kg * (1 + float(np.clip(rng.normal(0, u.mass_sigma_frac), -u.mass_bound_frac, u.mass_bound_frac)))
        scale_s = 1 + rng.uniform(-u.inertia_bound_frac, u.inertia_bound_frac, 3)
        scale_l = 1 + rng.uniform(-u.inertia_bound_frac, u.inertia_bound_frac, 3)
        js, jl = _scaled(js, scale_s), _scaled(jl, scale_l)
        jm = None if jm is None else _scaled(jm, 0.5 * (scale_s + scale_l))   # the middle between them
        cs = cs + np.clip(rng.normal(0, u.cog_sigma_m, 3), -u.cog_bound_m, u.cog_bound_m) * [1, 1, 0.4]
        cl = cl + np.clip(rng.normal(0, u.cog_sigma_m, 3), -u.cog_bound_m, u.cog_bound_m) * [1, 1, 0.4]
        off = np.column_stack([rng.uniform(-u.motor_position_bound_m, u.motor_position_bound_m, (4, 2)), np.zeros(4)])
        tilt = np.radians(np.minimum(np.abs(rng.normal(0, u.motor_tilt_sigma_deg, 4)), u.motor_tilt_bound_deg))
        az = rng.uniform(0, 2 * np.pi, 4)
        axes = np.column_stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
        k_t = k_t * (1 + np.clip(rng.normal(0, u.k_t_spread_frac, 4), -3 * u.k_t_spread_frac, 3 * u.k_t_spread_frac))
        return cls(m, js, jl, cs, cl, off, axes, k_t, int(seed), jm)

    def with_mismatch(self, mm: Mismatch) -> "Truth":
        """A deliberate difference from the nominal vehicle (tests, the ideal gap bench): mass and
        inertia scaled, the COG shifted at every size."""
        if mm == Mismatch():
            return self
        off = np.asarray(mm.cog_offset_m, dtype=float)
        return Truth(self.mass_kg * mm.mass_scale, self.inertia_s * mm.inertia_scale, self.inertia_l * mm.inertia_scale,
                     self.cog_s_m + off, self.cog_l_m + off, self.motor_offset_m, self.thrust_axes, self.k_t, self.seed,
                     None if self.inertia_m is None else self.inertia_m * mm.inertia_scale)

    def to_dict(self) -> dict:
        return {"mass_kg": self.mass_kg, "inertia_s_kg_m2": self.inertia_s.round(6).tolist(),
                "inertia_l_kg_m2": self.inertia_l.tolist(), "cog_s_m": self.cog_s_m.tolist(),
                "cog_l_m": self.cog_l_m.tolist(), "motor_tilt_deg": np.degrees(np.arccos(self.thrust_axes[:, 2])).tolist(),
                "k_t_n_per_rad_s2": self.k_t.tolist(), "seed": self.seed}


class RealisticPlant(GroundContact):
    """Truth plant with the realistic profile. Not thread-safe: one owner steps it."""

    profile_name = "realistic"

    def __init__(self, profile: PlantProfile, seed: int | None = 0, config: PlantConfig | None = None,
                 size_source: Callable[[], float] | None = None, initial_size_m: float | None = None,
                 initial_pos_enu_m=(0.0, 0.0, 0.0), voltage_source: Callable[[], float] | None = None):
        self.profile = profile
        self.profile_name = profile.name
        self.config = config or PlantConfig()
        self.truth = Truth.draw(profile, seed).with_mismatch(self.config.mismatch)
        b, r = profile.body, profile.rotor
        self.size_min_m, self.size_max_m = b.size_min_m, b.size_max_m
        self._size_source = size_source
        self.size_m = float(initial_size_m if initial_size_m is not None else b.size_max_m)
        self.size_target_m = self.size_m
        self.size_rate_m_s = 0.0
        self.size_obstruction_m: float | None = None
        self.size_stuck = False
        self.payload = None
        self.motor_scale = np.ones(4)
        self.f_ext_enu_n = np.asarray(self.config.f_ext_enu_n, dtype=float)
        self._spin = np.array([-1.0 if ccw else 1.0 for ccw in b.spin_ccw])   # yaw torque sign per rotor
        self._omega_nominal_max = math.sqrt(r.thrust_max_ref_n / r.k_t_n_per_rad_s2)
        self._omega_step = r.command_full_scale_rad_s / r.command_steps if r.command_steps else 0.0
        self._t_max_cmd_n = 6.5          # what the ESC accepts as a thrust command (clip), per motor
        self.thrust_cmd_n = np.zeros(4)
        self.omega_cmd_rad_s = np.zeros(4)
        self.omega_rad_s = np.zeros(4)
        self.x = np.zeros(13)
        self.x[0:3] = initial_pos_enu_m
        self.x[6] = 1.0
        self.acc_enu_m_s2 = np.zeros(3)
        self.t_s = 0.0
        self.on_ground = self.x[2] <= self.config.ground_z_m + 1e-6
        self.crashed = False
        self._voltage_source = voltage_source
        self._battery = None
        if voltage_source is None and profile.battery.enabled:
            from sim.battery import Battery, BatteryConfig, PowerModel

            bc = BatteryConfig(initial_soc=profile.battery.initial_soc)
            self._battery = Battery(bc, PowerModel(bc.power, b.size_min_m, b.size_max_m))
        self._u = np.zeros(4)
        self._mass_props_cache: tuple | None = None

    # ------------------------------------------------------------------ inputs
    def set_thrust_command_n(self, thrusts_n) -> None:
        """Rotor thrust commands (N), converted as the onboard side does: speed = sqrt(t / k_t)
        with the NOMINAL k_t, quantised to the ESC protocol's steps."""
        t = np.asarray(thrusts_n, dtype=float)
        if t.shape != (4,) or not np.all(np.isfinite(t)):
            raise ValueError(f"thrust command must be 4 finite values, got {thrusts_n!r}")
        self.thrust_cmd_n = np.clip(t, 0.0, self._t_max_cmd_n)
        omega = np.sqrt(self.thrust_cmd_n / self.profile.rotor.k_t_n_per_rad_s2)
        if self._omega_step > 0:
            omega = np.round(omega / self._omega_step) * self._omega_step
        self.omega_cmd_rad_s = omega

    def set_size_target_m(self, size_m: float) -> None:
        s = float(size_m)
        if not math.isfinite(s) or not (self.size_min_m - 1e-9 <= s <= self.size_max_m + 1e-9):
            raise ValueError(f"size {size_m!r} m is outside [{self.size_min_m}, {self.size_max_m}] m")
        self.size_target_m = min(max(s, self.size_min_m), self.size_max_m)

    def set_size_obstruction_m(self, min_m: float | None) -> None:
        if min_m is not None and not math.isfinite(min_m):
            raise ValueError(f"size obstruction must be finite or None, got {min_m!r}")
        self.size_obstruction_m = None if min_m is None else float(min_m)
        if self.size_obstruction_m is not None and self._size_source is None:
            self.size_m = min(max(self.size_m, self.size_obstruction_m), self.size_max_m)

    def attach_payload(self, payload) -> None:
        """A grasped object: anything with mass_kg, inertia_kg_m2 (3x3 about its COG), offset_m."""
        self.payload = payload

    def reset_state(self, x: np.ndarray) -> None:
        self.x = np.asarray(x, dtype=float).copy()
        self.on_ground = False

    def set_rotor_thrusts_n(self, thrusts_n) -> None:
        """Start the rotors spinning at these thrusts (e.g. hover at the first instant)."""
        t = np.clip(np.asarray(thrusts_n, dtype=float), 0.0, None)
        self.omega_rad_s = np.sqrt(t / self.truth.k_t)
        self.set_thrust_command_n(t)

    # -------------------------------------------------------------- properties
    def closure(self, size_m: float | None = None) -> float:
        s = self.size_m if size_m is None else size_m
        return min(1.0, max(0.0, (self.size_max_m - s) / (self.size_max_m - self.size_min_m)))

    def mass_properties(self, size_m: float | None = None):
        """(mass, J (3x3 about the COG), COG (3,), dJ/dL (3x3), rotor hubs (4, 3)) at a size.

        The hubs are where the rotors' forces act: the prop discs (``body.prop_z_m``, under the
        motors), not the motor mounts: a rotor's thrust and its in-plane drag H act on the blades,
        so the drag's pitching lever about the COG is the prop plane's depth (47 mm, not 27 mm)."""
        s = self.size_m if size_m is None else float(size_m)
        key = (s, id(self.payload))
        if self._mass_props_cache is not None and self._mass_props_cache[0] == key:
            return self._mass_props_cache[1]
        tr, b = self.truth, self.profile.body
        mass, inertia, cog, dj = mass_properties_at(s, self.size_min_m, self.size_max_m, tr.mass_kg, tr.inertia_s,
                                                    tr.inertia_l, tr.cog_s_m, tr.cog_l_m, self.payload, tr.inertia_m)
        half = s / 2 - b.motor_inset_m
        hubs = np.column_stack([CORNER_SIGNS * half, np.full(4, b.prop_z_m)]) + tr.motor_offset_m
        out = (mass, inertia, cog, dj, hubs)
        self._mass_props_cache = (key, out)
        return out

    @property
    def mass_kg(self) -> float:
        return float(self.mass_properties()[0])

    def voltage_v(self) -> float:
        if self._voltage_source is not None:
            return float(self._voltage_source())
        if self._battery is not None:
            return self._battery.voltage_v
        return self.profile.rotor.ref_voltage_v

    def omega_max_rad_s(self) -> float:
        """Speed ceiling at the present loaded voltage: t_max ∝ V^K2 (K2 = 1.694)."""
        r = self.profile.rotor
        if self._voltage_source is None and self._battery is None:
            return self._omega_nominal_max
        return self._omega_nominal_max * (self.voltage_v() / r.ref_voltage_v) ** (r.thrust_voltage_exponent / 2)

    def rotor_thrusts_n(self) -> np.ndarray:
        """Static rotor thrusts k_t,j Ω_j² (no aero, no ground effect), after fault scaling."""
        return self.truth.k_t * self.omega_rad_s ** 2 * self.motor_scale

    @property
    def thrusts_n(self) -> np.ndarray:
        """What healthy rotors give at their present speeds (before fault scaling)."""
        return self.truth.k_t * self.omega_rad_s ** 2

    @thrusts_n.setter
    def thrusts_n(self, value) -> None:
        self.set_rotor_thrusts_n(value)

    # ------------------------------------------------------------------- dynamics
    def _size_constants(self, size_m: float, size_rate_m_s: float) -> dict:
        """The size-dependent constants of a step, cached while the size (to 0.1 mm: inertia
        changes by < 0.05 %, far below any mass-property error; the servo dithers by more than
        10 µm between steps) and the payload stay; the rate term is redone each step."""
        key = (round(size_m, 4), id(self.payload), self.payload is None)
        cached = getattr(self, "_size_cache", None)
        if cached is not None and cached[0] == key:
            out = cached[1]
            if out["rate"] != size_rate_m_s:
                out = dict(out, rate=size_rate_m_s, djw=out["dj"] * size_rate_m_s,
                           dJ=(out["dj"] * size_rate_m_s).tolist())
                self._size_cache = (key, out)
            return out
        a, r = self.profile.aero, self.profile.rotor
        mass, inertia, cog, dj, hubs = self.mass_properties(size_m)
        if not self.profile.rigid_body.inertia_rate_torque:
            dj = np.zeros((3, 3))
        arms = hubs - cog
        inv = np.linalg.inv(inertia)
        out = {
            "mass": mass, "inertia": inertia, "inertia_inv": inv, "djw": dj * size_rate_m_s,
            "dj": dj, "rate": size_rate_m_s,
            "arms": arms, "arms_cols": (arms[:, 0].copy(), arms[:, 1].copy(), arms[:, 2].copy()),
            "axes": self.truth.thrust_axes,
            "kdrag": np.array([a.rotor_drag_k_d_kg_rad, a.rotor_drag_k_d_kg_rad, a.induced_inflow_k_z_kg_rad]),
            "cd": np.asarray(a.frame_drag_c_d_n_s2_m2, dtype=float),
            "lin": np.asarray(a.linear_drag_n_s_per_m, dtype=float), "lin_f": tuple(a.linear_drag_n_s_per_m),
            "yaw": self._spin * r.kappa_m,
            "ge": a.ground_effect, "radius": r.rotor_radius_m, "kh": a.translational_lift_k_h_kg_m,
            "kflap": a.flapping_k_flap_kg_m_rad,
            # ground-effect height: unchanged by the hubs' move to the prop plane (the same heights as
            # with the motor mounts as hubs; hub_height_landed_m is the calibrated offset)
            "z_off": (self.profile.body.hub_height_landed_m - self.config.ground_z_m
                      + self.profile.body.motor_z_m - self.profile.body.prop_z_m),
            "loss": 1.0 - a.thrust_loss_at_s_frac * self.closure(size_m),
            # plain-float copies for _xdot_fast
            "arms_f": [tuple(v) for v in arms.tolist()], "axes_f": [tuple(v) for v in self.truth.thrust_axes.tolist()],
            "yaw_f": (self._spin * r.kappa_m).tolist(),
            "kd_f": a.rotor_drag_k_d_kg_rad, "kz_f": a.induced_inflow_k_z_kg_rad,
            "cd_f": tuple(a.frame_drag_c_d_n_s2_m2),
            "J": inertia.tolist(), "Jinv": inv.tolist(), "dJ": (dj * size_rate_m_s).tolist(),
            "unit_wrench": None,
        }
        if not (a.ground_effect or a.translational_lift_k_h_kg_m or a.rotor_drag_k_d_kg_rad
                or a.induced_inflow_k_z_kg_rad or a.flapping_k_flap_kg_m_rad):
            # (6, 4): [force; torque] (body FLU) per newton of each rotor's thrust, as _xdot_fast sums them
            axes = self.truth.thrust_axes
            out["unit_wrench"] = np.vstack([axes.T, (np.cross(arms, axes) + (self._spin * r.kappa_m)[:, None] * axes).T])
        self._size_cache = (key, out)
        return out

    def _step_constants(self, omega_rotor: np.ndarray, size_m: float, size_rate_m_s: float) -> dict:
        """Everything that stays fixed over one integration step (size and rotor speeds held)."""
        c = dict(self._size_constants(size_m, size_rate_m_s))
        t0 = self.truth.k_t * omega_rotor * omega_rotor * self.motor_scale * c["loss"]
        c["t0"], c["om"] = t0, omega_rotor
        c["f_ext"] = tuple(self.f_ext_enu_n.tolist())
        c["rotors"] = list(zip(c["arms_f"], c["axes_f"], t0.tolist(), omega_rotor.tolist(), c["yaw_f"]))
        # no rotor aerodynamics: the rotors' wrench does not depend on the state, sum it once per step
        c["held"] = (c["unit_wrench"] @ t0).tolist() if c["unit_wrench"] is not None else None
        return c

    @staticmethod
    def _cross_rows(w: np.ndarray, cols) -> np.ndarray:
        """w × arms[j] for every row j (arms given as its three columns)."""
        ax, ay, az = cols
        out = np.empty((4, 3))
        out[:, 0] = w[1] * az - w[2] * ay
        out[:, 1] = w[2] * ax - w[0] * az
        out[:, 2] = w[0] * ay - w[1] * ax
        return out

    def _wrench(self, x: np.ndarray, rot: np.ndarray, c: dict):
        """(force_flu_n, torque_flu_nm, rotor thrusts) at state x with the step's constants."""
        w = x[10:13]
        arms = c["arms"]
        v_b = rot.T @ x[3:6]
        v_loc = v_b + self._cross_rows(w, c["arms_cols"])
        t = c["t0"]
        if c["ge"]:
            z_hub = np.maximum(x[2] + c["z_off"] + arms @ rot[2], c["radius"] / 2)
            t = t / (1.0 - (c["radius"] / (4 * z_hub)) ** 2)
        if c["kh"]:
            t = t + c["kh"] * (v_loc[:, 0] ** 2 + v_loc[:, 1] ** 2)
        f_each = t[:, None] * c["axes"] - c["om"][:, None] * (v_loc * c["kdrag"])
        speed = math.sqrt(v_b[0] * v_b[0] + v_b[1] * v_b[1] + v_b[2] * v_b[2])
        force = f_each.sum(axis=0) - speed * c["cd"] * v_b - c["lin"] * v_b
        ax_, ay_, az_ = c["arms_cols"]
        fx, fy, fz = f_each[:, 0], f_each[:, 1], f_each[:, 2]
        torque = np.array([ay_ @ fz - az_ @ fy, az_ @ fx - ax_ @ fz, ax_ @ fy - ay_ @ fx]) + (c["yaw"] * t) @ c["axes"]
        if c["kflap"]:   # -k_flap Ω (v × e_z) = -k_flap Ω (v_y, -v_x, 0)
            om = c["om"]
            torque = torque - c["kflap"] * np.array([om @ v_loc[:, 1], -(om @ v_loc[:, 0]), 0.0])
        return force, torque, t

    def _xdot(self, x: np.ndarray, c: dict) -> np.ndarray:
        return np.array(self._xdot_fast(x.tolist(), c))

    def _xdot_fast(self, x: list, c: dict) -> list:
        """dx/dt in plain floats (the plant steps at 500 Hz in real time; numpy's per-call cost
        on 3-vectors would dominate). Same physics as :meth:`_wrench` (tests compare them)."""
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = x
        # rotation body -> world
        r00 = 1 - 2 * (qy * qy + qz * qz); r01 = 2 * (qx * qy - qw * qz); r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz); r11 = 1 - 2 * (qx * qx + qz * qz); r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy); r21 = 2 * (qy * qz + qw * qx); r22 = 1 - 2 * (qx * qx + qy * qy)
        # body airspeed
        bx = r00 * vx + r10 * vy + r20 * vz
        by = r01 * vx + r11 * vy + r21 * vz
        bz = r02 * vx + r12 * vy + r22 * vz
        kd, kz = c["kd_f"], c["kz_f"]
        ge, rad, zoff, kh = c["ge"], c["radius"], c["z_off"], c["kh"]
        fx = fy = fz = tx = ty = tz = 0.0
        flx = fly = 0.0
        held = c["held"]
        if held is not None:   # no rotor aerodynamics: the wrench of the step (same sums as below)
            fx, fy, fz, tx, ty, tz = held
        for (ax, ay, az), (nx, ny, nz), t, om, yaw in (c["rotors"] if held is None else ()):
            lx = bx + wy * az - wz * ay
            ly = by + wz * ax - wx * az
            lz = bz + wx * ay - wy * ax
            if ge:
                zh = pz + zoff + r20 * ax + r21 * ay + r22 * az
                if zh < rad / 2:
                    zh = rad / 2
                ratio = rad / (4 * zh)
                t = t / (1.0 - ratio * ratio)
            if kh:
                t = t + kh * (lx * lx + ly * ly)
            ex = t * nx - om * kd * lx
            ey = t * ny - om * kd * ly
            ez = t * nz - om * kz * lz
            fx += ex; fy += ey; fz += ez
            tx += ay * ez - az * ey + yaw * t * nx
            ty += az * ex - ax * ez + yaw * t * ny
            tz += ax * ey - ay * ex + yaw * t * nz
            flx += om * ly
            fly -= om * lx
        kflap = c["kflap"]
        if kflap:
            tx -= kflap * flx
            ty -= kflap * fly
        speed = math.sqrt(bx * bx + by * by + bz * bz)
        cdx, cdy, cdz = c["cd_f"]
        dx, dy, dz = c["lin_f"]
        fx -= (speed * cdx + dx) * bx
        fy -= (speed * cdy + dy) * by
        fz -= (speed * cdz + dz) * bz
        m = c["mass"]
        fex, fey, fez = c["f_ext"]
        ax_w = (r00 * fx + r01 * fy + r02 * fz + fex) / m
        ay_w = (r10 * fx + r11 * fy + r12 * fz + fey) / m
        az_w = (r20 * fx + r21 * fy + r22 * fz + fez) / m - GRAVITY_M_S2
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = c["J"]
        jwx = j00 * wx + j01 * wy + j02 * wz
        jwy = j10 * wx + j11 * wy + j12 * wz
        jwz = j20 * wx + j21 * wy + j22 * wz
        (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = c["dJ"]
        mx = tx - (wy * jwz - wz * jwy) - (d00 * wx + d01 * wy + d02 * wz)
        my = ty - (wz * jwx - wx * jwz) - (d10 * wx + d11 * wy + d12 * wz)
        mz = tz - (wx * jwy - wy * jwx) - (d20 * wx + d21 * wy + d22 * wz)
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = c["Jinv"]
        return [vx, vy, vz, ax_w, ay_w, az_w,
                0.5 * (-qx * wx - qy * wy - qz * wz), 0.5 * (qw * wx + qy * wz - qz * wy),
                0.5 * (qw * wy - qx * wz + qz * wx), 0.5 * (qw * wz + qx * wy - qy * wx),
                i00 * mx + i01 * my + i02 * mz, i10 * mx + i11 * my + i12 * mz, i20 * mx + i21 * my + i22 * mz]

    def _xdot_numpy(self, x: np.ndarray, c: dict) -> np.ndarray:
        """Reference form of :meth:`_xdot_fast` in numpy (tests compare the two)."""
        rot = rotmat_from_quat(x[6:10])
        force, torque, _ = self._wrench(x, rot, c)
        w = x[10:13]
        inertia = c["inertia"]
        acc = (rot @ force + self.f_ext_enu_n) / c["mass"]
        acc[2] -= GRAVITY_M_S2
        jw = inertia @ w
        wdot = c["inertia_inv"] @ (torque - np.cross(w, jw) - c["djw"] @ w)
        out = np.empty(13)
        out[0:3] = x[3:6]
        out[3:6] = acc
        out[6:10] = quat_rate(x[6:10], w)
        out[10:13] = wdot
        return out

    def xdot(self, x: np.ndarray, omega_rotor: np.ndarray, size_m: float, size_rate_m_s: float = 0.0) -> np.ndarray:
        """dx/dt of the rigid body at fixed rotor speeds and size (for tests and the cross-check)."""
        return self._xdot(np.asarray(x, dtype=float), self._step_constants(np.asarray(omega_rotor, float), size_m, size_rate_m_s))

    def wrench_body(self, x: np.ndarray, omega_rotor: np.ndarray, size_m: float):
        """(force_flu_n, torque_flu_nm) on the body at state x, rotor speeds and size."""
        c = self._step_constants(np.asarray(omega_rotor, float), size_m, 0.0)
        f, tq, _ = self._wrench(np.asarray(x, float), rotmat_from_quat(x[6:10]), c)
        return f, tq

    # ------------------------------------------------------------------------ step
    def _advance_size(self, dt: float) -> None:
        before = self.size_m
        if self._size_source is not None:
            self.size_m = float(self._size_source())
        elif not self.size_stuck:
            cfg = self.config
            rate = (self.size_target_m - self.size_m) / cfg.servo_sigma_s
            rate = max(-cfg.servo_max_rate_m_s, min(cfg.servo_max_rate_m_s, rate))
            lo = max(self.size_min_m, self.size_obstruction_m or 0.0)
            self.size_m = float(np.clip(self.size_m + rate * dt, lo, self.size_max_m))
        self.size_rate_m_s = (self.size_m - before) / dt

    def _advance_rotors(self, dt: float) -> np.ndarray:
        """Exact first-order step of the rotor speeds; returns the speeds at mid-step, which the
        body integration holds over the step (second-order accurate in the thrust's timing)."""
        r = self.profile.rotor
        target = np.minimum(self.omega_cmd_rad_s, self.omega_max_rad_s()) if not self.crashed else np.zeros(4)
        if r.lag == "thrust":   # one first-order lag on each thrust (Ω² ∝ thrust), up and down alike
            now, goal = self.omega_rad_s ** 2, target ** 2
            self.omega_rad_s = np.sqrt(goal + (now - goal) * math.exp(-dt / r.tau_up_s))
            return np.sqrt(goal + (now - goal) * math.exp(-0.5 * dt / r.tau_up_s))
        up = target > self.omega_rad_s
        tau = np.where(up, r.tau_up_s, r.tau_down_s)
        gap = self.omega_rad_s - target
        self.omega_rad_s = target + gap * np.exp(-dt / tau)
        return target + gap * np.exp(-0.5 * dt / tau)

    def step(self, dt_s: float | None = None) -> PlantState:
        dt = self.config.dt_s if dt_s is None else dt_s
        if dt != self.config.dt_s:
            raise ValueError("the plant integrates with its configured dt_s")
        self._advance_size(dt)
        omega_mid = self._advance_rotors(dt)
        if self._battery is not None:
            self._battery.step(dt, self._battery.power.power_w(self.rotor_thrusts_n(), self.size_m))
        if self.crashed:
            self.t_s += dt
            return self.state()
        v_before = self.x[3:6].copy()
        c = self._step_constants(omega_mid, self.size_m, self.size_rate_m_s)
        if self.on_ground:
            # the rotors' and the air's vertical force (f_ext excluded), from the fast derivative
            lift_n = (self._xdot_fast(self.x.tolist(), c)[5] + GRAVITY_M_S2) * c["mass"] - c["f_ext"][2]
            if lift_n <= c["mass"] * GRAVITY_M_S2:
                self._rest_on_ground()
                self.t_s += dt
                return self.state()
        self._advance(np.array(self._rk4(self.x.tolist(), c, dt)), v_before, dt)
        self.t_s += dt
        return self.state()

    def _rk4(self, x: list, c: dict, dt: float) -> list:
        f = self._xdot_fast
        h = dt / 2
        k1 = f(x, c)
        k2 = f([a + h * b for a, b in zip(x, k1)], c)
        k3 = f([a + h * b for a, b in zip(x, k2)], c)
        k4 = f([a + dt * b for a, b in zip(x, k3)], c)
        out = [a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
        n = math.sqrt(out[6] ** 2 + out[7] ** 2 + out[8] ** 2 + out[9] ** 2)
        out[6:10] = [v / n for v in out[6:10]]
        return out

    def state(self) -> PlantState:
        return self._state_with(self.rotor_thrusts_n())
