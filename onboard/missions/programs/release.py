"""The release: go to the drop point, hover, open the ring until it lets go, then wait until the
thrust settles at the vehicle's own weight."""
from __future__ import annotations

import numpy as np

from onboard.interface.schemas import Release
from onboard.missions.context import ProgramContext
from onboard.missions.planning import ShiftedSize
from onboard.missions.programs import program
from onboard.model import GRAVITY_M_S2


@program(Release)
def release(ctx: ProgramContext, s: Release):
    cfg, lim = ctx.cfg, ctx.limits
    yield ctx.move("release goto", np.asarray(s.pos_enu_m, float), lim.transit_speed_m_s)
    contact = ctx.payload_contact_m if ctx.payload_contact_m is not None else ctx.anchor.size_m
    mass = ctx.payload.mass_kg if ctx.payload is not None else 0.0
    released: dict = {}

    def opened(seg, snap, t_rel):
        if snap.size_m > contact + cfg.release_margin_m:
            released["thrust_held_n"] = ctx.mean_thrust(0.3)
            return True
        return False

    expand = ctx.size_move(lim.size_max_m, start_s=cfg.release_settle_s)
    yield ctx.hover("release open", expand, opened, expand.end_time_s,
                      overtime_s=cfg.release_timeout_s)
    ctx.set_payload(None, None)
    opening = ShiftedSize(expand, ctx.snap.t_s - ctx.seg.t0_s)
    settle: dict = {}

    def settled(seg, snap, t_rel):
        mg = ctx.model_mass() * GRAVITY_M_S2
        err = abs(ctx.mean_thrust(cfg.thrust_settle_s) - mg) / mg
        settle["err"] = err
        return t_rel >= max(cfg.thrust_settle_s, seg.duration_s) and err < cfg.thrust_settle_frac

    yield ctx.hover("release settle", opening, settled,
                      max(0.5, expand.end_time_s - (ctx.snap.t_s - ctx.seg.t0_s)),
                      overtime_s=cfg.release_timeout_s)
    return {"released_kg": mass, "thrust_sum_held_n": round(released["thrust_held_n"], 3),
            "thrust_sum_after_n": round(ctx.mean_thrust(0.5), 3),
            "thrust_settle_err_frac": round(settle.get("err", float("nan")), 4)}
