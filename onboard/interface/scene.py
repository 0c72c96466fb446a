"""The 3D scene of a flight as Foxglove entities: the vehicle as it is (four modules at the measured
size, motors, propeller discs coloured by thrust, the payload when held), the reference path ahead,
the path flown, and the mission's geometry (openings, objects, the release point).

Used by the flight log (onboard/service/scene_log.py) and the live view (groundstation/view), so
a log and a live flight look the same. Geometry comes from the vehicle model (onboard/model):
module k sits at the corner with signs CORNER_SIGNS[k] and moves with the size L; its L-shaped
rim (side ``square_side_m``, width ``rim_width_m``) is drawn as two boxes, the rails between
modules as thin bars. Frames: ``world`` (ENU) and ``<vehicle_id>/body`` (FLU).
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from onboard.frames import quat_from_rotmat, quat_from_yaw
from onboard.interface import foxglove as fx

MODULE_RGBA = (0.16, 0.17, 0.19, 1.0)
RAIL_RGBA = (0.62, 0.64, 0.68, 1.0)
MOTOR_RGBA = (0.05, 0.05, 0.05, 1.0)
PAYLOAD_RGBA = (0.80, 0.55, 0.25, 0.95)
PATH_AHEAD_RGBA = (0.20, 0.90, 0.35, 1.0)
PATH_FLOWN_RGBA = (0.25, 0.70, 1.00, 0.9)
OPENING_RGBA = (1.00, 0.55, 0.10, 0.9)
WALL_RGBA = (0.55, 0.57, 0.62, 0.55)
OBJECT_RGBA = (0.80, 0.55, 0.25, 0.6)
AREA_RGBA = (0.20, 0.80, 0.30, 0.35)
PROP_DISC_M = 0.004


@dataclass(frozen=True)
class PayloadView:
    """What the scene draws of a held object: its shape, full extents and COG in the body frame."""

    shape: str
    dims_m: tuple[float, float, float]
    offset_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def payload_view(payload, catalogue, grasp_objects=()) -> PayloadView:
    """Shape and extents of a held :class:`~onboard.model.Payload`: its catalogue entry, else the
    mission's grasp step (:func:`grasp_objects`), else a 10 cm cube."""
    shape, dims = "box", (0.1, 0.1, 0.1)
    if payload.name in catalogue:
        o = catalogue[payload.name]
        shape, dims = o.shape, tuple(o.dimensions_m)
    else:
        for name, s, d, _ in grasp_objects:
            if name == payload.name:
                shape, dims = s, d
    return PayloadView(shape, tuple(float(v) for v in dims), tuple(float(v) for v in payload.offset_m))


def _prop_geometry(motor_cfg) -> tuple[float, float]:
    """(radius, body z) of the propeller discs (the model's own values where it has them)."""
    radius = getattr(motor_cfg, "prop_radius_m", 0.0508)   # GEMFAN 4023: 4 inch
    z = getattr(motor_cfg, "prop_z_m", motor_cfg.z_m - motor_cfg.height_m / 2 - 0.005)
    return float(radius), float(z)


def thrust_rgba(thrust_n: float, limit_n: float) -> tuple[float, float, float, float]:
    """Blue at rest to red at the per-motor limit."""
    f = min(max(float(thrust_n) / limit_n, 0.0), 1.0) if math.isfinite(thrust_n) else 0.0
    return (0.2 + 0.8 * f, 0.45 * (1 - f) + 0.1, 1.0 - 0.9 * f, 0.35)


class VehicleScene:
    """Entities of one vehicle; ``vehicle_entity`` caches the geometry per millimetre of size."""

    def __init__(self, model, vehicle_id: str):
        self.model = model
        self.vehicle_id = vehicle_id
        self.frame = fx.body_frame(vehicle_id)
        c = model.config
        self._side = c.module.square_side_m
        self._rim = c.module.rim_width_m
        self._thick = c.module.thickness_m
        self._z = c.module.z_m
        self._motor = c.motor
        self._prop_r, self._prop_z = _prop_geometry(c.motor)
        self._limit_n = c.rotor.thrust_max_n
        self._cache: dict[int, tuple[list, list, list]] = {}

    # ----------------------------------------------------------------- geometry
    def module_boxes(self, size_m: float) -> list[tuple[tuple, tuple]]:
        """(centre, size) in the body frame of the eight boxes of the four L-shaped modules."""
        h, s, w = size_m / 2, self._side, self._rim
        a = ((h - s / 2, h - w / 2), (s, w))                  # the strip along x
        b = ((h - w / 2, h - w - (s - w) / 2), (w, s - w))    # the strip along y
        out = []
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1)):   # modules 1..4 (model.CORNER_SIGNS)
            for (cx, cy), (lx, ly) in (a, b):
                out.append(((sx * cx, sy * cy, self._z), (lx, ly, self._thick)))
        return out

    def _geometry(self, size_m: float):
        key = int(round(size_m * 1000))
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        size = key / 1000
        cubes = [fx.cube(c, d, MODULE_RGBA) for c, d in self.module_boxes(size)]
        gap = size - 2 * self._side                             # rails between modules (0 at S)
        if gap > 1e-3:
            h, w, t = size / 2, self._rim, self._thick / 2
            for cx, cy, lx, ly in ((0, h - w / 2, gap, w / 2), (0, -(h - w / 2), gap, w / 2),
                                   (h - w / 2, 0, w / 2, gap), (-(h - w / 2), 0, w / 2, gap)):
                cubes.append(fx.cube((cx, cy, self._z), (lx, ly, t), RAIL_RGBA))
        motors = self.model.motor_positions_m(size)
        cyl = [fx.cylinder(p, 2 * self._motor.radius_m, self._motor.height_m, MOTOR_RGBA) for p in motors]
        if len(self._cache) > 512:
            self._cache.clear()
        self._cache[key] = (cubes, cyl, [(float(p[0]), float(p[1])) for p in motors])
        return self._cache[key]

    # ----------------------------------------------------------------- entities
    def vehicle_entity(self, t_ns: int, size_m: float, thrusts_n=None,
                       payload: PayloadView | None = None, label: str | None = None) -> dict:
        size = min(max(float(size_m), self.model.size_min_m), self.model.size_max_m) \
            if math.isfinite(size_m) else self.model.size_max_m
        cubes, cyl, motor_xy = self._geometry(size)
        thrusts = list(thrusts_n) if thrusts_n is not None else [0.0] * 4
        props = [fx.cylinder((x, y, self._prop_z), 2 * self._prop_r, PROP_DISC_M, thrust_rgba(f, self._limit_n))
                 for (x, y), f in zip(motor_xy, thrusts)]
        cubes = list(cubes)
        spheres = []
        if payload is not None:
            if payload.shape == "box":
                cubes.append(fx.cube(payload.offset_body_m, payload.dims_m, PAYLOAD_RGBA))
            elif payload.shape == "cylinder":
                props.append(fx.cylinder(payload.offset_body_m, payload.dims_m[0], payload.dims_m[2], PAYLOAD_RGBA))
            else:
                spheres.append({**fx.sphere(payload.offset_body_m, 1.0, PAYLOAD_RGBA),
                                "size": fx.vec(payload.dims_m)})
        text = label if label is not None else f"{self.vehicle_id}  L {size * 1000:.0f} mm"
        return fx.entity(t_ns, f"{self.vehicle_id}/vehicle", self.frame, frame_locked=True,
                         metadata={"vehicle_id": self.vehicle_id, "size_m": f"{size:.4f}",
                                   "payload": payload is not None},
                         cubes=cubes, cylinders=cyl + props, spheres=spheres,
                         texts=[fx.text((0.0, 0.0, 0.12), text)])

    def path_entity(self, t_ns: int, name: str, points: Iterable, rgba) -> dict:
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        pts = pts[np.isfinite(pts).all(axis=1)]
        return fx.entity(t_ns, f"{self.vehicle_id}/{name}", fx.WORLD_FRAME,
                         lines=[fx.line(pts, rgba)] if len(pts) >= 2 else [])

    def transforms(self, t_ns: int, pos_enu_m, quat_wxyz) -> dict:
        return fx.frame_transforms(fx.frame_transform(t_ns, fx.WORLD_FRAME, self.frame, pos_enu_m, quat_wxyz))


class PathTrail:
    """The path flown: a point every ``spacing_m``, the last ``max_points`` of them (30 m at the
    defaults: bounded memory and message size on a long flight). ``version`` counts the points
    added, so an unchanged trail (hovering) need not be sent again."""

    def __init__(self, spacing_m: float = 0.05, max_points: int = 600):
        from collections import deque

        self.spacing_m = spacing_m
        self.points: deque = deque(maxlen=max_points)
        self.version = 0

    def add(self, pos_enu_m) -> None:
        p = (float(pos_enu_m[0]), float(pos_enu_m[1]), float(pos_enu_m[2]))
        if not all(math.isfinite(v) for v in p):
            return
        if self.points and math.dist(self.points[-1], p) < self.spacing_m:
            return
        self.points.append(p)
        self.version += 1

    def with_current(self, pos_enu_m) -> list:
        """The trail up to the vehicle's current position."""
        return [*self.points, tuple(float(v) for v in pos_enu_m)]


# ----------------------------------------------------------------------------- mission geometry
def opening_axes(normal_enu) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, u, v): the crossing direction and the opening's width and height axes, as the mission
    file defines them (horizontal crossing: width horizontal, height vertical; a frame lying flat:
    width along x, height along y)."""
    n = np.asarray(normal_enu, dtype=float)
    n = n / np.linalg.norm(n)
    if abs(n[2]) > math.cos(math.radians(45)):
        u = np.array([1.0, 0.0, 0.0]) - n[0] * n
        u /= np.linalg.norm(u)
    else:
        u = np.cross([0.0, 0.0, 1.0], n)
        u /= np.linalg.norm(u)
    return n, u, np.cross(n, u)


def axes_quat(n, u, v) -> tuple[float, float, float, float]:
    """[w, x, y, z] of the rotation whose columns are the box axes (n, u, v)."""
    return tuple(float(x) for x in quat_from_rotmat(np.column_stack([n, u, v])))


def opening_frame(t_ns: int, entity_id: str, centre, normal, width_m: float, height_m: float,
                  bar_m: float = 0.02, label: str = "") -> dict:
    """Four bars around a rectangular opening (its frame), in the world."""
    n, u, v = opening_axes(normal)
    q = axes_quat(n, u, v)
    c = np.asarray(centre, dtype=float)
    hw, hh = width_m / 2, height_m / 2
    cubes = []
    for s in (-1, 1):
        cubes.append(fx.cube(c + u * s * (hw + bar_m / 2), (bar_m, bar_m, height_m + 2 * bar_m), OPENING_RGBA, q))
        cubes.append(fx.cube(c + v * s * (hh + bar_m / 2), (bar_m, width_m, bar_m), OPENING_RGBA, q))
    texts = [fx.text(c + v * (hh + 0.08), label)] if label else []
    return fx.entity(t_ns, entity_id, cubes=cubes, texts=texts,
                     metadata={"width_m": width_m, "height_m": height_m})


def object_entity(t_ns: int, entity_id: str, shape: str, dims_m, pos_enu_m, yaw_rad: float = 0.0,
                  rgba=OBJECT_RGBA, label: str = "") -> dict:
    q = quat_from_yaw(yaw_rad)
    texts = [fx.text(np.asarray(pos_enu_m, float) + (0, 0, dims_m[2] / 2 + 0.08), label)] if label else []
    if shape == "box":
        return fx.entity(t_ns, entity_id, cubes=[fx.cube(pos_enu_m, dims_m, rgba, q)], texts=texts)
    if shape == "cylinder":
        return fx.entity(t_ns, entity_id, cylinders=[fx.cylinder(pos_enu_m, dims_m[0], dims_m[2], rgba)], texts=texts)
    return fx.entity(t_ns, entity_id, spheres=[{**fx.sphere(pos_enu_m, 1.0, rgba), "size": fx.vec(dims_m)}],
                     texts=texts)


def area_entity(t_ns: int, entity_id: str, centre_enu_m, size_xy_m, label: str = "") -> dict:
    c = (float(centre_enu_m[0]), float(centre_enu_m[1]), float(centre_enu_m[2]) + 0.005)
    texts = [fx.text((c[0], c[1], c[2] + 0.1), label)] if label else []
    return fx.entity(t_ns, entity_id, cubes=[fx.cube(c, (size_xy_m[0], size_xy_m[1], 0.01), AREA_RGBA)], texts=texts)


def grasp_objects(mission, catalogue) -> list[tuple[str, str, tuple, tuple]]:
    """(name, shape, dims, pos) of every object a mission grasps (catalogue or inline dims)."""
    out = []
    for step in mission.steps:
        if type(step).__struct_config__.tag != "grasp":
            continue
        if step.object_id is not None and step.object_id in catalogue:
            o = catalogue[step.object_id]
            out.append((o.object_id, o.shape, tuple(o.dimensions_m), tuple(step.object_pos_enu_m)))
        elif step.dimensions_m is not None:
            out.append(("object", "box", tuple(step.dimensions_m), tuple(step.object_pos_enu_m)))
    return out


def mission_entities(t_ns: int, mission, catalogue, prefix: str) -> list[dict]:
    """The world as the mission describes it: openings, objects to grasp, release points."""
    out = []
    for i, step in enumerate(mission.steps):
        tag = type(step).__struct_config__.tag
        if tag == "cross_gap":
            out.append(opening_frame(t_ns, f"{prefix}/step{i}/opening", step.centre_enu_m, step.normal_enu,
                                     step.width_m, step.height_m,
                                     label=f"{step.width_m * 100:.0f} x {step.height_m * 100:.0f} cm"))
        elif tag == "release":
            x, y, z = step.pos_enu_m
            out.append(fx.entity(t_ns, f"{prefix}/step{i}/release",
                                 spheres=[fx.sphere((x, y, z), 0.05, AREA_RGBA)],
                                 lines=[fx.line([(x, y, z), (x, y, 0.0)], AREA_RGBA, 1.0)],
                                 texts=[fx.text((x, y, z + 0.1), "release")]))
    for j, (name, shape, dims, pos) in enumerate(grasp_objects(mission, catalogue)):
        out.append(object_entity(t_ns, f"{prefix}/object{j}", shape, dims, pos, label=name))
    return out
