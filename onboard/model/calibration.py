"""Reproducible fit of the free geometry so that the component model reproduces Table I.

The paper gives the total mass, the inertia at S and L size and the COG at L size (Table I),
but not the geometry behind them. Masses and dimensions of the bought parts are fixed
(datasheet values in vehicle.toml); the fit moves only the values marked [fit] there, within
physical bounds (every part stays on the module rim, outside the grabbing area), with a weak
prior toward the nominal values so the solution is unique. Run:

    ringrotor-onboard model --fit            # report
    ringrotor-onboard model --fit --write    # update onboard/model/vehicle.toml in place
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from onboard.model.config import DEFAULT_PATH, VehicleConfig, load_vehicle_config
from onboard.model.vehicle import VehicleModel

# Table I of the paper.
TABLE_I = {
    "mass_kg": 1.665,
    "inertia_l_diag_kg_m2": (0.0380, 0.0459, 0.0823),
    "inertia_s_diag_kg_m2": (0.0144, 0.0188, 0.0317),
    "cog_l_m": (-0.027, -0.009, 0.000),
}
TOL_INERTIA_REL = 0.03
TOL_COG_M = 0.003


@dataclass(frozen=True)
class FitResult:
    config: VehicleConfig
    residuals: dict
    values: dict


def _free_parameters(cfg: VehicleConfig) -> list[tuple[str, str, float, float]]:
    """(section, key, lower, upper) of every fitted value, bounds keeping parts on the rim."""
    w = cfg.module.rim_width_m
    side = cfg.module.square_side_m
    free = [
        ("module", "thickness_m", 0.005, 0.06),
        # The props stay inside the ring's square (the paper's largest dimension is L itself):
        # the motor axis sits at least one prop radius in from the outer corner, under the rim.
        ("motor", "inset_m", cfg.motor.prop_radius_m, max(cfg.motor.prop_radius_m, w) + 1e-6),
        ("motor", "z_m", -0.05, 0.0),
    ]
    for name, part in cfg.mounted().items():
        dx, dy, _ = part.dims_m
        # The part's inner edge stays on the rim strip it is mounted on: never in the opening.
        on_x, on_y = (w, side) if part.rim == "x" else (side, w)
        free += [
            (name, "inset_x_m", dx / 2, max(dx / 2, on_x - dx / 2) + 1e-6),
            (name, "inset_y_m", dy / 2, max(dy / 2, on_y - dy / 2) + 1e-6),
            (name, "z_m", -0.05, 0.05),
        ]
    return free


def _with_values(cfg: VehicleConfig, free, theta) -> VehicleConfig:
    raw = msgspec.to_builtins(cfg)
    parts = {p["name"]: p for p in raw["mounted_parts"]}
    for (section, key, _, _), value in zip(free, theta):
        (parts[section] if section in parts else raw[section])[key] = float(value)
    return msgspec.convert(raw, VehicleConfig)


def evaluate(model: VehicleModel) -> dict:
    """Table-I quantities of a model and the relative / absolute errors."""
    jl = np.diag(model.at(model.size_max_m).inertia_kg_m2)
    js = np.diag(model.at(model.size_min_m).inertia_kg_m2)
    cog = model.at(model.size_max_m).cog_m
    return {
        "mass_kg": float(model.at(model.size_max_m).mass_kg),
        "inertia_l_diag_kg_m2": jl.tolist(),
        "inertia_s_diag_kg_m2": js.tolist(),
        "cog_l_m": cog.tolist(),
        "cog_s_m": model.at(model.size_min_m).cog_m.tolist(),
        "inertia_l_rel_err": (jl / np.array(TABLE_I["inertia_l_diag_kg_m2"]) - 1).tolist(),
        "inertia_s_rel_err": (js / np.array(TABLE_I["inertia_s_diag_kg_m2"]) - 1).tolist(),
        "cog_l_err_m": (cog - np.array(TABLE_I["cog_l_m"])).tolist(),
    }


def fit(cfg: VehicleConfig | None = None) -> FitResult:
    from scipy.optimize import least_squares

    cfg = cfg or load_vehicle_config()
    free = _free_parameters(cfg)
    lo = np.array([f[2] for f in free])
    hi = np.array([f[3] for f in free])
    # Start from, and regularise toward, the middle of the physical bounds: the result does not
    # depend on the values currently stored, so re-running the fit reproduces them.
    theta0 = 0.5 * (lo + hi)
    scale = np.maximum(hi - lo, 1e-3)

    def residual(theta):
        e = evaluate(VehicleModel(_with_values(cfg, free, theta)))
        return np.concatenate([
            np.array(e["inertia_l_rel_err"]) / 0.005,
            np.array(e["inertia_s_rel_err"]) / 0.005,
            np.array(e["cog_l_err_m"]) / 0.0005,
            0.05 * (theta - theta0) / scale,  # weak prior toward the middle of the bounds
        ])

    sol = least_squares(residual, theta0, bounds=(lo, hi), x_scale=scale, xtol=1e-12, ftol=1e-12, max_nfev=2000)
    fitted = _with_values(cfg, free, sol.x)
    ev = evaluate(VehicleModel(fitted))
    values = {f"{s}.{k}": float(v) for (s, k, _, _), v in zip(free, sol.x)}
    return FitResult(fitted, ev, values)


def write_fitted_values(values: dict, path: Path = DEFAULT_PATH) -> None:
    """Rewrite the [fit] values in the TOML file in place, keeping comments and layout."""
    text = path.read_text()
    section = None
    out = []
    for line in text.splitlines(keepends=True):
        m = re.match(r"^\[(\w+)\]", line)
        if m:
            section = m.group(1)
        nm = re.match(r'^name\s*=\s*"(\w+)"', line)
        if nm:
            section = nm.group(1)
        km = re.match(r"^(\w+)(\s*=\s*)([-+0-9.eE]+)(.*)$", line.rstrip("\n"))
        if km and f"{section}.{km.group(1)}" in values:
            v = values[f"{section}.{km.group(1)}"]
            line = f"{km.group(1)}{km.group(2)}{v:.4f}{km.group(4)}\n"
        out.append(line)
    path.write_text("".join(out))
    load_vehicle_config(path)  # still valid
