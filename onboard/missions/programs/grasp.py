"""The grasp: approach (never through the object), align the ring plane with the object's COG,
contract until the ring stalls against it (contact detection: the measured size rate far below
the servo model's), then the payload: known (catalogue, step) or estimated in flight."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.frames import rot_z, yaw_from_quat
from onboard.interface.catalogue import shape_inertia
from onboard.interface.schemas import Grasp
from onboard.missions.context import MissionFailed, ProgramContext
from onboard.missions.payload_estimator import PayloadEstimator
from onboard.missions.planning import ShiftedSize, SizeSchedule
from onboard.missions.programs import program
from onboard.model import Payload
from onboard.service.ports import VehicleSnapshot


@dataclass(frozen=True)
class Grabbed:
    """The object a grasp step closes on."""

    name: str
    shape: str
    dims_m: tuple[float, float, float]
    mass_kg: float | None                     # None: unknown, estimated in flight
    inertia_kg_m2: tuple[float, float, float] | None


def resolve_object(ctx: ProgramContext, s: Grasp) -> Grabbed:
    if s.object_id is not None:
        o = ctx.catalogue[s.object_id]
        return Grabbed(o.object_id, o.shape, o.dimensions_m, o.mass_kg, o.inertia_kg_m2)
    return Grabbed("object", "box", s.dimensions_m, s.mass_kg, s.inertia_kg_m2)


@program(Grasp)
def grasp(ctx: ProgramContext, s: Grasp):
    cfg, lim = ctx.cfg, ctx.limits
    obj = resolve_object(ctx, s)
    o = np.asarray(s.object_pos_enu_m, float)
    half_h = obj.dims_m[2] / 2
    z_below = o[2] - half_h - cfg.grasp_clear_m - cfg.vehicle_half_height_m
    from_below = z_below >= cfg.grasp_min_approach_z_m
    z_app = z_below if from_below else o[2] + half_h + cfg.grasp_clear_m + cfg.vehicle_half_height_m
    # 1. approach: change height where we are, then move horizontally (never through the object)
    a = ctx.anchor
    legs = [np.array([a.pos_enu_m[0], a.pos_enu_m[1], z_app]), np.array([o[0], o[1], z_app])]
    open_size = SizeSchedule(a.size_m) if abs(a.size_m - lim.size_max_m) < 1e-4 else ctx.size_move(lim.size_max_m)
    for i, p in enumerate(legs):
        if np.linalg.norm(p - ctx.anchor.pos_enu_m) > 1e-3:
            yield ctx.move(f"grasp approach {i + 1}", p, lim.transit_speed_m_s, size=open_size)
            open_size = None
    if open_size is not None and open_size.ramps:
        yield ctx.hover("grasp open", open_size, ctx.size_reached(lim.size_max_m), open_size.end_time_s)
    # 2. rise (or descend) so the ring plane is at the object's COG height; settle there
    unknown = obj.mass_kg is None
    if unknown:
        ctx.estimator = PayloadEstimator(ctx.model.config.mass.total_kg, cfg.estimator)
    align = ctx.move("grasp align", o, cfg.grasp_rise_speed_m_s, tol_m=cfg.grasp_tol_m,
                     settle_s=cfg.grasp_settle_s, overtime_s=6.0)
    align.pause = _off_axis_pause(ctx, o)
    yield align
    thrust_before = ctx.mean_thrust(0.5)
    baseline = False
    if unknown:
        baseline = ctx.estimator.mark_baseline(ctx.model_cog_xy(ctx.snap.size_m))
    # 3. contract below the object's footprint until the ring stalls against it
    footprint = max(obj.dims_m[0], obj.dims_m[1])
    expect_contact = ctx.model.size_for_opening_m(footprint)
    squeeze = max(expect_contact - cfg.grasp_squeeze_m, lim.size_min_m)
    contact: dict = {}
    contract = ctx.size_move(squeeze)

    def stalled(seg, snap, t_rel):
        return contact_detected(ctx, snap, contact)

    def no_object(seg, snap, t_rel):
        if snap.size_m <= lim.size_min_m + 0.002:
            return "grasp: the ring closed to S size without touching the object"
        return None

    yield ctx.hover("grasp contract", contract, stalled, contract.end_time_s, monitor=no_object,
                      overtime_s=3.0)
    t_contact = ctx.snap.t_s
    squeezing = ShiftedSize(contract, t_contact - ctx.seg.t0_s)  # L_ref keeps closing to ``squeeze``
    contact_size = contact["size_m"]
    ctx.anchor.size_m = squeeze  # keep squeezing: L_ref stays below the contact size
    # 4. the object is held: the model's payload changes at once (known) or when estimated
    snap = ctx.snap
    rel_body = rot_z(yaw_from_quat(snap.quat_wxyz)).T @ (o - np.asarray(snap.pos_enu_m, float))
    if obj.dims_m[0] >= obj.dims_m[1]:  # the ring centres the object along the squeezed axis
        rel_body[0] = 0.0
    else:
        rel_body[1] = 0.0
    data = {"contact_size_m": round(contact_size, 4), "expected_contact_size_m": round(expect_contact, 4),
            "thrust_sum_before_n": round(thrust_before, 3), "object": obj.name,
            "align_paused_s": align.data.get("paused_s", 0.0)}
    if not unknown:
        ctx.set_payload(Payload(obj.mass_kg, ctx.body_inertia(obj.inertia_kg_m2, snap), rel_body,
                                  name=obj.name), contact_size)
        data.update(payload_kg=obj.mass_kg, estimated=False)
    else:
        est_box: dict = {}
        ctx.estimator.reset()

        def converged(seg, snap, t_rel):
            est = ctx.estimator.estimate(ctx.model_cog_xy(snap.size_m))
            est_box["est"] = est
            interim = est.payload_mass_kg if baseline else est.total_mass_kg - ctx.model.config.mass.total_kg
            if est.elapsed_s >= cfg.estimate_interim_s and 0.0 < interim <= lim.max_payload_kg:
                # Fly with the running estimate meanwhile (the regression does not depend on
                # the controller's model), so the vehicle sags less while it converges.
                ctx.set_payload(Payload(interim, ctx.body_inertia(shape_inertia("box", obj.dims_m, interim),
                                                                     snap), rel_body, name=obj.name),
                                  contact_size)
            return est.converged and (not baseline or est.payload_mass_kg > 0)

        yield ctx.hover("grasp estimate", squeezing, converged, 0.0,
                          overtime_s=cfg.estimate_timeout_s)
        squeezing = ShiftedSize(squeezing, ctx.snap.t_s - ctx.seg.t0_s)
        est = est_box["est"]
        mass = est.payload_mass_kg if baseline else est.total_mass_kg - ctx.model.config.mass.total_kg
        if not (math.isfinite(mass) and mass > 0):
            raise MissionFailed(f"grasp: implausible payload estimate {mass:.3f} kg")
        off = rel_body.copy()
        if baseline:
            off[:2] = np.clip(est.payload_offset_xy_m, -footprint / 2, footprint / 2)
        inertia = shape_inertia("box", obj.dims_m, mass)
        ctx.set_payload(Payload(mass, ctx.body_inertia(inertia, snap), off, name=obj.name), contact_size)
        ctx.estimator = None
        data.update(payload_kg=round(mass, 4), estimated=True, baseline=baseline,
                    estimate_time_s=round(ctx.snap.t_s - t_contact, 3),
                    estimate_rel_std=round(est.rel_std, 4),
                    offset_xy_m=[round(x, 4) for x in off[:2]])
    yield ctx.hover("grasp hold", squeezing, lambda seg, sn, t: t >= cfg.grasp_hold_s,
                      cfg.grasp_hold_s)
    data["thrust_sum_after_n"] = round(ctx.mean_thrust(0.7), 3)
    return data


def _off_axis_pause(ctx: ProgramContext, object_pos_enu_m: np.ndarray):
    """The rise waits while the vehicle is more than ``grasp_align_pause_m`` off the object's
    vertical axis (a vehicle that overshot the approach, or lags its reference, swings back under
    the object: rising meanwhile the rim meets the object's bottom edge)."""
    cfg = ctx.cfg
    paused = {"s": 0.0, "last": None}

    def pause(seg, snap, t_rel) -> bool:
        off = float(np.hypot(*(np.asarray(snap.pos_enu_m[:2], float) - object_pos_enu_m[:2])))
        last, paused["last"] = paused["last"], snap.t_s
        if off <= cfg.grasp_align_pause_m:
            return False
        if last is not None:
            paused["s"] += snap.t_s - last
        if paused["s"] > cfg.grasp_align_max_pause_s:
            raise MissionFailed(f"grasp: the vehicle stayed {off:.2f} m off the object's axis (limit "
                                f"{cfg.grasp_align_pause_m:g} m) for {cfg.grasp_align_max_pause_s:g} s below it")
        seg.data["paused_s"] = round(paused["s"], 3)
        return True
    return pause


def contact_detected(ctx: ProgramContext, snap: VehicleSnapshot, out: dict) -> bool:
    """The size stalls above its target: measured rate far below the servo model's, on fresh
    telemetry (a size that stopped coming in is not a size that stopped moving)."""
    cfg = ctx.cfg
    hist = [h for h in ctx.size_hist if h[0] >= snap.t_s - 0.08]
    if len(hist) < 4:
        return False
    if max(h[3] for h in hist) > cfg.contact_max_telemetry_age_s:
        out.pop("since", None)
        return False
    (t0, l0, _, _), (t1, l1, _, _) = hist[0], hist[-1]
    err = np.mean([l - r for _, l, r, _ in hist])  # > 0: the target is below the size
    rate = (l0 - l1) / (t1 - t0)
    expected = err / cfg.servo.sigma_s
    if err > cfg.contact_min_error_m and rate < cfg.contact_stall_frac * expected:
        out.setdefault("since", snap.t_s)
        if snap.t_s - out["since"] >= cfg.contact_confirm_s:
            out["size_m"] = float(snap.size_m)
            return True
    else:
        out.pop("since", None)
    return False
