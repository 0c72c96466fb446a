"""``ringrotor-onboard model``: the vehicle model at one size, as JSON or a readable table."""
from __future__ import annotations

import argparse
import json

import numpy as np

from onboard.clitools import finite_float
from onboard.errors import ModelError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--size", type=finite_float, default=None,
                   help="ring size L in m (side of the square footprint), 0.284..0.414; default 0.414")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--config", default=None, help="vehicle TOML (default: the packaged vehicle.toml)")
    p.add_argument("--payload-mass", type=finite_float, default=None, metavar="KG")
    p.add_argument("--payload-inertia", type=finite_float, nargs="+", default=None, metavar="KG_M2",
                   help="3 values (diagonal) or 9 values (row-major), about the payload's COG")
    p.add_argument("--payload-offset", type=finite_float, nargs=3, default=None, metavar="M",
                   help="payload COG in body FLU from the geometric centre")
    p.add_argument("--fit", action="store_true", help="re-run the Table I calibration fit and report it")
    p.add_argument("--write", action="store_true", help="with --fit: write the fitted values to the TOML")


def _payload(args):
    from onboard.model import Payload

    if args.payload_mass is None:
        if args.payload_inertia is not None or args.payload_offset is not None:
            raise ModelError("--payload-inertia/--payload-offset need --payload-mass")
        return None
    inertia = np.zeros((3, 3))
    if args.payload_inertia is not None:
        vals = np.array(args.payload_inertia)
        if vals.size == 3:
            inertia = np.diag(vals)
        elif vals.size == 9:
            inertia = vals.reshape(3, 3)
        else:
            raise ModelError(f"--payload-inertia takes 3 or 9 values, got {vals.size}")
    offset = np.array(args.payload_offset if args.payload_offset is not None else (0.0, 0.0, 0.0))
    return Payload(mass_kg=args.payload_mass, inertia_kg_m2=inertia, offset_m=offset)


def run(args) -> int:
    from onboard.model import VehicleModel
    from onboard.model.allocation import wrench_to_thrusts

    if args.write and not args.fit:
        raise ModelError("--write only applies with --fit")
    if args.fit:
        return _run_fit(args)
    model = VehicleModel.from_toml(args.config) if args.config else VehicleModel.default()
    size = model.check_size(args.size if args.size is not None else model.size_max_m)
    params = model.at(size, _payload(args))
    hover = wrench_to_thrusts(params.allocation, params.hover_thrust_n, np.zeros(3),
                              params.thrust_min_n, params.thrust_max_n)
    out = params.to_dict()
    out["thrust_max_n"] = params.thrust_max_n
    out["hover_thrusts_n"] = hover.thrusts_n.tolist()
    out["inner_opening_m"] = model.inner_opening_m(size)
    if args.json:
        print(json.dumps(out))
        return 0
    _print_table(out)
    return 0


def _print_table(out: dict) -> None:
    fmt = lambda v: " ".join(f"{x:9.5f}" for x in v)  # noqa: E731
    print(f"Ring-Rotor model at L = {out['size_m']:.3f} m  (inner opening {out['inner_opening_m']:.3f} m)")
    print(f"  mass            {out['mass_kg']:.4f} kg")
    print(f"  COG (FLU)       {fmt(out['cog_m'])} m")
    print("  inertia about COG [kg·m²]")
    for row in out["inertia_kg_m2"]:
        print(f"                  {fmt(row)}")
    print("  motors (FLU) [m]                     spin")
    for j, (pos, ccw) in enumerate(zip(out["motor_positions_m"], out["motor_spin_ccw"])):
        print(f"    {j + 1}             {fmt(pos)}   {'CCW' if ccw else 'CW'}")
    print("  allocation [T, tau_x, tau_y, tau_z] = A t")
    for row in out["allocation"]:
        print(f"                  {fmt(row)}")
    print(f"  thrust limits   [{out['thrust_min_n']}, {out['thrust_max_n']}] N per motor")
    print(f"  hover thrusts   {fmt(out['hover_thrusts_n'])} N")


def _run_fit(args) -> int:
    from onboard.model.calibration import TABLE_I, fit, write_fitted_values
    from onboard.model.config import DEFAULT_PATH, load_vehicle_config

    path = args.config or DEFAULT_PATH
    result = fit(load_vehicle_config(path))
    if args.json:
        print(json.dumps({"values": result.values, "residuals": result.residuals}))
    else:
        r = result.residuals
        print("Table I calibration fit")
        for key, label in (("inertia_l_diag_kg_m2", "J at L"), ("inertia_s_diag_kg_m2", "J at S")):
            rel = r[key.replace("diag_kg_m2", "rel_err")]
            print(f"  {label}: model {np.round(r[key], 5)}  paper {TABLE_I[key]}  rel. err {np.round(rel, 4)}")
        print(f"  COG at L: model {np.round(r['cog_l_m'], 4)}  paper {TABLE_I['cog_l_m']}  "
              f"err {np.round(r['cog_l_err_m'], 4)} m")
        print(f"  mass: {r['mass_kg']:.4f} kg")
        for k, v in result.values.items():
            print(f"  {k:24s} = {v:.4f}")
    if args.write:
        write_fitted_values(result.values, path)
        print(f"wrote {path}")
    return 0
