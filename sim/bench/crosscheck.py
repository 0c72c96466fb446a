"""``ringrotor-sim bench crosscheck``: our realistic plant against RotorPy, an independent physics.

RotorPy (Folk et al., PyPI ``rotorpy`` 3.0.0, ``rotorpy.vehicles.multirotor.Multirotor``) is
configured with OUR nominal mass, inertia about the COG, rotor hubs relative to the COG
(arms and the hubs' height), k_t, k_c/k_t, rotor drag k_d, induced inflow k_z, frame drag C_D,
motor time constant; the terms RotorPy lacks are switched off in ours (ground effect, the
thrust loss at S: the size is fixed at L; battery sag; command quantisation; the per-seed truth
draw: the nominal vehicle; spin-down slower than spin-up: one time constant). Both fly:

- ``closed_loop``: the same PID (Lee 2010, onboard/control/baselines) at 100 Hz on each plant's
  true state, from 2.5 m off a hover point (up to ~2 m/s), for 5 s;
- ``open_loop``: the 5 s motor-thrust sequence that PID commanded on OUR plant, replayed without
  feedback in both. Open loop the vehicle is unstable (rotor drag acts below the COG: the
  drag-tilt coupling grows at ~1.8 s⁻¹, e^9 over 5 s), so this is the severe test: any difference
  in the modelled wrench grows into the 5 s figures.

Reported: position and attitude difference after 5 s (goal: 2 cm, 2°) and their maxima, plus
how far the vehicle moved (so the agreement is not the trivial one of a vehicle at rest).
Differences in modelling (docs/sim.md): RotorPy integrates rotor speeds and the body together
with RK45 per call; ours steps the rotor speeds exactly (first order) and then the body with
RK4 at 2 ms, the speeds held over the step.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from sim.bench.common import print_table, results_dir, write_json
from sim.profile import PlantProfile, load_profile

DURATION_S = 5.0
CONTROL_DT_S = 0.01
GOAL_POS_M = 0.02
GOAL_ATT_DEG = 2.0
CLOSED_LOOP_START_ENU_M = (2.0, -1.5, 1.0)    # the PID flies from here to hover at (0, 0, 1.5)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    p.add_argument("--out", type=Path, default=None, help="JSON path (default results/bench_crosscheck.json)")


def comparable_profile(profile: PlantProfile | None = None) -> PlantProfile:
    """The realistic profile with the terms RotorPy lacks switched off."""
    import msgspec

    p = profile or load_profile("realistic")
    r = msgspec.structs.replace
    return r(p, name=f"{p.name}-crosscheck",
             rotor=r(p.rotor, tau_down_s=p.rotor.tau_up_s, command_steps=0),
             aero=r(p.aero, ground_effect=False, thrust_loss_at_s_frac=0.0, translational_lift_k_h_kg_m=0.0),
             battery=r(p.battery, enabled=False))


def rotorpy_params(plant) -> dict:
    """RotorPy's quad_params from our nominal plant at its present (fixed) size."""
    prof = plant.profile
    mass, inertia, cog, _, hubs = plant.mass_properties()
    arms = hubs - cog
    spin = np.array([-1.0 if ccw else 1.0 for ccw in prof.body.spin_ccw])
    a, r = prof.aero, prof.rotor
    return {
        "mass": mass, "Ixx": inertia[0, 0], "Iyy": inertia[1, 1], "Izz": inertia[2, 2],
        "Ixy": inertia[0, 1], "Iyz": inertia[1, 2], "Ixz": inertia[0, 2],
        "num_rotors": 4, "rotor_radius": r.rotor_radius_m,
        "rotor_pos": {f"r{j + 1}": arms[j].copy() for j in range(4)},
        "rotor_directions": spin, "rI": np.zeros(3),
        "c_Dx": a.frame_drag_c_d_n_s2_m2[0], "c_Dy": a.frame_drag_c_d_n_s2_m2[1], "c_Dz": a.frame_drag_c_d_n_s2_m2[2],
        "k_eta": r.k_t_n_per_rad_s2, "k_m": r.kappa_m * r.k_t_n_per_rad_s2,
        "k_d": a.rotor_drag_k_d_kg_rad, "k_z": a.induced_inflow_k_z_kg_rad, "k_h": 0.0,
        "k_flap": a.flapping_k_flap_kg_m_rad,   # the same -k_flap Ω (v × e_z) in both (signed: the blow-back < 0)
        "tau_m": r.tau_up_s, "rotor_speed_min": 0.0, "rotor_speed_max": 1e5, "motor_noise_std": 0.0,
    }


def hover_thrusts(plant) -> np.ndarray:
    """Thrusts with zero torque (incl. yaw) and total weight, from the plant's own geometry."""
    mass, _, cog, _, hubs = plant.mass_properties()
    arms = hubs - cog
    spin = np.array([-1.0 if ccw else 1.0 for ccw in plant.profile.body.spin_ccw])
    alloc = np.vstack([np.ones(4), arms[:, 1], -arms[:, 0], spin * plant.profile.rotor.kappa_m])
    return np.linalg.solve(alloc, [mass * 9.81, 0.0, 0.0, 0.0]), alloc


def _angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    d = abs(float(np.dot(q1 / np.linalg.norm(q1), q2 / np.linalg.norm(q2))))
    return math.degrees(2 * math.acos(min(1.0, d)))


class _Pair:
    """Our plant and RotorPy's multirotor, stepped with the same commands."""

    def __init__(self, start_enu_m):
        from rotorpy.vehicles.multirotor import Multirotor

        from sim.physics import RealisticPlant

        self.ours = RealisticPlant(comparable_profile(), seed=None, initial_pos_enu_m=start_enu_m)
        self.ours.reset_state(self.ours.x.copy())
        self.hover, self.alloc = hover_thrusts(self.ours)
        self.ours.set_rotor_thrusts_n(self.hover)
        k_t = self.ours.profile.rotor.k_t_n_per_rad_s2
        self.k_t = k_t
        self.rp = Multirotor(rotorpy_params(self.ours), control_abstraction="cmd_motor_speeds", aero=True,
                             integrator_kwargs={"method": "RK45", "rtol": 1e-9, "atol": 1e-10})
        self.rp_state = {"x": np.asarray(start_enu_m, float), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
                         "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.sqrt(self.hover / k_t)}
        self.substeps = int(round(CONTROL_DT_S / self.ours.config.dt_s))

    def ours_state(self) -> np.ndarray:
        return self.ours.x.copy()

    def rp_state_vec(self) -> np.ndarray:
        s = self.rp_state
        q = s["q"]
        return np.concatenate([s["x"], s["v"], [q[3], q[0], q[1], q[2]], s["w"]])

    def step(self, thrusts_ours: np.ndarray, thrusts_rp: np.ndarray) -> None:
        self.ours.set_thrust_command_n(thrusts_ours)
        for _ in range(self.substeps):
            self.ours.step()
        cmd = np.sqrt(np.clip(thrusts_rp, 0.0, 6.5) / self.k_t)
        self.rp_state = self.rp.step(self.rp_state, {"cmd_motor_speeds": cmd}, CONTROL_DT_S)


def _summary(case: str, a: np.ndarray, b: np.ndarray) -> dict:
    pos_err = np.linalg.norm(a[:, 0:3] - b[:, 0:3], axis=1)
    att_err = np.array([_angle_deg(x[6:10], y[6:10]) for x, y in zip(a, b)])
    tilt = np.array([math.degrees(2 * math.acos(min(1.0, math.hypot(x[6], x[9])))) for x in a])
    return {"case": case, "duration_s": DURATION_S,
            "pos_diff_end_m": float(pos_err[-1]), "att_diff_end_deg": float(att_err[-1]),
            "pos_diff_max_m": float(pos_err.max()), "att_diff_max_deg": float(att_err.max()),
            "travel_m": float(np.linalg.norm(a[-1, 0:3] - a[0, 0:3])),
            "max_speed_m_s": float(np.linalg.norm(a[:, 3:6], axis=1).max()), "max_tilt_deg": float(tilt.max()),
            "goal_met": bool(pos_err[-1] <= GOAL_POS_M and att_err[-1] <= GOAL_ATT_DEG)}


def open_loop(commands: np.ndarray) -> dict:
    """Both plants fly ``commands`` (N, 4) rotor thrusts from the closed-loop case's start."""
    pair = _Pair(CLOSED_LOOP_START_ENU_M)
    ours, rp = [pair.ours_state()], [pair.rp_state_vec()]
    for u in commands:
        pair.step(u, u)
        ours.append(pair.ours_state())
        rp.append(pair.rp_state_vec())
    return _summary("open_loop", np.array(ours), np.array(rp))


def closed_loop() -> dict:
    from onboard.control.base import ReferenceWindow  # noqa: F401  (the controller contract)
    from onboard.control.baselines import LeePidController
    from onboard.control.trajectories import ConstantSize, Hold, ReferenceBuilder
    from onboard.model import VehicleModel

    model = VehicleModel.default()
    pair = _Pair(CLOSED_LOOP_START_ENU_M)
    hold = np.array([0.0, 0.0, 1.5])
    builder = ReferenceBuilder(model, Hold(hold, DURATION_S + 1.0), ConstantSize(pair.ours.size_m))
    ctrl_a, ctrl_b = LeePidController(model), LeePidController(model)
    ours, rp, commands = [pair.ours_state()], [pair.rp_state_vec()], []
    for k in range(int(round(DURATION_S / CONTROL_DT_S))):
        t = k * CONTROL_DT_S
        ref, params = builder.build(t, pair.ours.size_m)
        ua = ctrl_a.step(t, pair.ours_state(), ref, params).thrusts_n
        ub = ctrl_b.step(t, pair.rp_state_vec(), ref, params).thrusts_n
        pair.step(ua, ub)
        commands.append(ua)
        ours.append(pair.ours_state())
        rp.append(pair.rp_state_vec())
    return _summary("closed_loop", np.array(ours), np.array(rp)), np.array(commands)


def crosscheck() -> dict:
    import rotorpy

    prof = comparable_profile()
    closed, commands = closed_loop()
    rows = [open_loop(commands), closed]
    return {"rows": rows, "rotorpy_version": getattr(rotorpy, "__version__", "3.0.0"),
            "profile": {"name": prof.name, "kind": prof.kind, "size_m": prof.body.size_max_m},
            "goal": {"pos_m": GOAL_POS_M, "att_deg": GOAL_ATT_DEG},
            "switched_off_in_ours": ["ground effect", "thrust loss at S (size fixed at L)", "battery sag",
                                     "command quantisation", "per-seed truth draw", "slower spin-down",
                                     "translational lift (0 in both)"]}


def run(args) -> int:
    try:
        import rotorpy  # noqa: F401
    except ImportError:
        print("ringrotor-sim bench crosscheck: rotorpy is not installed (pip install '.[sim]')", file=sys.stderr)
        return 2
    data = crosscheck()
    out = args.out or results_dir() / "bench_crosscheck.json"
    write_json(out, data)
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    print_table(["case", "pos_diff_end_m", "att_diff_end_deg", "pos_diff_max_m", "travel_m", "max_speed_m_s",
                 "max_tilt_deg", "goal_met"],
                [[r[k] for k in ("case", "pos_diff_end_m", "att_diff_end_deg", "pos_diff_max_m", "travel_m",
                                 "max_speed_m_s", "max_tilt_deg", "goal_met")] for r in data["rows"]],
                title=f"bench crosscheck: realistic plant vs RotorPy {data['rotorpy_version']} (size L, 5 s)")
    print(f"wrote {out}")
    return 0
