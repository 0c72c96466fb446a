"""The simulated vehicle's world: walls with openings (gaps, holes), graspable objects, areas.

Independent of time pacing: call :meth:`World.step` after every plant step (in-process closed
loop or the real-time sim vehicle alike).

- **Vehicle solid:** the ring's four rim strips (outer square of side L, inner opening
  L − 2 rim_width, thickness ``vehicle.thickness_m``) and the four prop discs (GEMFAN 4023,
  r = 50.8 mm, under the motors; from the sim's vehicle description, sim/truth_vehicle.toml) at the vehicle's pose. Touching a wall or
  frame with either is a collision (the part is named).
- **Floor:** the vehicle stands on feet ``vehicle.gear_height_m`` below its origin (the plant's
  ground is ``floor_z_m + gear_height_m``). A floor contact is a collision when it is faster than
  ``touchdown_speed_max_m_s`` (0.5 m/s), tilted more than ``touchdown_tilt_max_deg`` (30°), or
  made by a prop or the frame instead of the feet.
- **Start:** ``[start] pos_enu_m`` (and ``yaw_enu_rad``) is where the vehicle stands; the sim
  uses it unless told otherwise. :meth:`World.check_start` refuses a pose inside an obstacle.
- **Gaps:** a wall (or a plate lying flat) with a rectangular opening = four panels (boxes).
  Touching a panel is a collision; the smallest clearance to each gap's panels is tracked.
  Clearance = smallest distance between the rim and the panels, from points sampled along the
  edges of both (exact per point; edge-to-edge distances within a fraction of a millimetre).
- **Objects:** the sim's own true objects (sim/worlds/objects.toml, by ``object_id``; not the
  mission side's catalogue) or inline, hanging at a
  known spot (held from above, so the vehicle can rise around it from below) or resting on the
  floor. Capture: while the object's footprint (its cross-section at the ring's plane) lies inside
  the ring's opening, contracting until the opening touches it captures it: the servo stalls at
  footprint + 2 rim_width (:class:`ObstructableServo` from :meth:`World.make_plant`, the plant's
  own size model via :meth:`Plant.set_size_obstruction_m`, or a servo board's
  ``set_obstruction_min_size_m`` given to :meth:`World.attach`), the plant carries it as a
  :class:`~sim.truth_vehicle.Payload`. Opening the ring past the contact size drops it: it falls and
  rests on the floor.
- **Config:** versioned TOML (``sim/worlds/*.toml``), see :func:`load_world`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec
import numpy as np

from onboard.errors import ConfigError
from onboard.frames import rot_z, rotmat_from_quat  # pure math (one home); the physics here is the sim's own
from onboard.interface.missionfile import read_toml
from sim.plant_types import GRAVITY_M_S2
from sim.truth_vehicle import Payload, TruthVehicle, load_truth_vehicle

if TYPE_CHECKING:   # the plant (and casadi under it) only where a plant is made: the world's
    from sim.plant import Plant, PlantConfig   # geometry is read by ringrotor-gs view --world too

WORLDS_DIR = Path(__file__).with_name("worlds")
SCHEMA_VERSION = 1
_EDGE_SAMPLES = 41
_TRACK_CLEARANCE_M = 0.25  # clearances above this are not tracked exactly (reported as inf)
_TRACK_RESOLUTION_M = 0.0005  # a new minimum smaller than this below the last is not re-evaluated


# ============================================================================ config
class _Cfg(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


def _positive(where: str, *values: float) -> None:
    if not all(math.isfinite(v) and v > 0 for v in values):
        raise ValueError(f"{where} must be positive finite numbers")


class VehicleGeometry(_Cfg):
    thickness_m: float = 0.08        # vertical extent of the rim (motors and mounted parts)
    z_centre_m: float = 0.0          # body z of its middle
    # Assumed (the paper does not describe the landing gear): four feet under the modules' outer
    # corners, 13 mm below the prop discs (body z -0.047 m), so a level vehicle stands on its feet.
    gear_height_m: float = 0.06
    prop_thickness_m: float = 0.01   # blade height of a GEMFAN 4023 (assumed)

    def __post_init__(self):
        _positive("vehicle: thickness_m, gear_height_m, prop_thickness_m",
                  self.thickness_m, self.gear_height_m, self.prop_thickness_m)


class StartConfig(_Cfg):
    """Where the vehicle stands at the start (its origin; z below the feet is raised onto them)."""

    pos_enu_m: tuple[float, float, float]
    yaw_enu_rad: float = 0.0


class GapConfig(_Cfg):
    """A rectangular opening centred at ``centre_enu_m`` in a plate normal to ``normal_enu``.
    Horizontal normal: ``width_m`` horizontal, ``height_m`` vertical. Vertical normal (a frame
    lying flat): ``width_m`` along x, ``height_m`` along y."""

    name: str
    centre_enu_m: tuple[float, float, float]
    normal_enu: tuple[float, float, float]
    width_m: float
    height_m: float
    wall_thickness_m: float = 0.04
    wall_extent_m: float = 1.0       # solid beyond each edge of the opening

    def __post_init__(self):
        _positive(f"gap {self.name}: width_m, height_m, wall_thickness_m, wall_extent_m",
                  self.width_m, self.height_m, self.wall_thickness_m, self.wall_extent_m)
        if math.hypot(*self.normal_enu) < 1e-6:
            raise ValueError(f"gap {self.name}: normal_enu must not be zero")


class ObjectConfig(_Cfg):
    """A graspable object: ``object_id`` from the sim's objects (sim/worlds/objects.toml), or
    shape + dimensions + mass."""

    name: str
    pos_enu_m: tuple[float, float, float]          # its COG
    object_id: str | None = None
    shape: str | None = None                       # box | cylinder | ellipsoid
    dimensions_m: tuple[float, float, float] | None = None
    mass_kg: float | None = None
    yaw_rad: float = 0.0
    support: str = "hanging"                       # hanging (held from above) | floor

    def __post_init__(self):
        if self.support not in ("hanging", "floor"):
            raise ValueError(f"object {self.name}: support must be 'hanging' or 'floor'")
        if self.object_id is None and (self.shape is None or self.dimensions_m is None or self.mass_kg is None):
            raise ValueError(f"object {self.name}: give object_id, or shape, dimensions_m and mass_kg")


class AreaConfig(_Cfg):
    name: str
    centre_enu_m: tuple[float, float, float]
    size_m: tuple[float, float]                    # x, y extents on the floor

    def __post_init__(self):
        _positive(f"area {self.name}: size_m", *self.size_m)


class WorldConfig(_Cfg):
    schema_version: int
    name: str
    description: str = ""
    floor_z_m: float = 0.0
    touchdown_speed_max_m_s: float = 0.5    # a faster floor contact is a crash
    touchdown_tilt_max_deg: float = 30.0    # a more tilted floor contact is a crash
    start: StartConfig | None = None
    vehicle: VehicleGeometry = VehicleGeometry()
    gaps: list[GapConfig] = []
    objects: list[ObjectConfig] = []
    areas: list[AreaConfig] = []


def load_world(path: Path | str) -> WorldConfig:
    """Read a world TOML (a path, or a name in sim/worlds/); :class:`ConfigError` naming the field."""
    p = Path(path)
    if not p.suffix and not p.exists():
        p = WORLDS_DIR / f"{p}.toml"
    doc = read_toml(p)  # ConfigError naming the file when unreadable or not TOML
    if doc.get("schema_version") != SCHEMA_VERSION:
        raise ConfigError(f"{p}: schema_version must be {SCHEMA_VERSION}")
    try:
        return msgspec.convert(doc, WorldConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{p}: {exc}") from None


# ============================================================================ geometry
@dataclass(frozen=True)
class Obb:
    centre: np.ndarray     # (3,) world
    rot: np.ndarray        # (3, 3) columns = box axes in the world
    half: np.ndarray       # (3,) half extents




def obb_overlap(a: Obb, b: Obb) -> bool:
    """Separating-axis test of two oriented boxes (touching counts as overlapping)."""
    r = a.rot.T @ b.rot
    t = a.rot.T @ (b.centre - a.centre)
    abs_r = np.abs(r) + 1e-12
    if np.any(np.abs(t) > a.half + abs_r @ b.half):
        return False
    if np.any(np.abs(r.T @ t) > a.half @ abs_r + b.half):
        return False
    for i in range(3):
        for j in range(3):
            i1, i2, j1, j2 = (i + 1) % 3, (i + 2) % 3, (j + 1) % 3, (j + 2) % 3
            ra = a.half[i1] * abs_r[i2, j] + a.half[i2] * abs_r[i1, j]
            rb = b.half[j1] * abs_r[i, j2] + b.half[j2] * abs_r[i, j1]
            if abs(t[i2] * r[i1, j] - t[i1] * r[i2, j]) > ra + rb:
                return False
    return True


def signed_distance(points: np.ndarray, box: Obb) -> np.ndarray:
    """Signed distance (negative inside) of world points (M, 3) to a box."""
    local = (points - box.centre) @ box.rot
    q = np.abs(local) - box.half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    return outside + np.minimum(q.max(axis=1), 0.0)


def _edge_template() -> tuple[np.ndarray, np.ndarray]:
    """Start corners (12, 3) and directions (12, 3) of a unit cube's edges, s in [-1, 1]."""
    starts, dirs = [], []
    for axis in range(3):
        o1, o2 = (axis + 1) % 3, (axis + 2) % 3
        for s1 in (-1.0, 1.0):
            for s2 in (-1.0, 1.0):
                c = np.zeros(3)
                c[o1], c[o2] = s1, s2
                d = np.zeros(3)
                d[axis] = 1.0
                starts.append(c)
                dirs.append(d)
    return np.array(starts), np.array(dirs)


_EDGE_BASE, _EDGE_DIR = _edge_template()
_U = np.linspace(-1.0, 1.0, _EDGE_SAMPLES)


def edge_points(box: Obb, near: np.ndarray | None = None, radius_m: float = math.inf) -> np.ndarray:
    """Points along the 12 edges of ``box``; with ``near``, only the parts within ``radius_m``."""
    base = box.centre + (_EDGE_BASE * box.half) @ box.rot.T        # (12, 3)
    d = (_EDGE_DIR * box.half) @ box.rot.T                          # (12, 3): s = ±1 at the ends
    lo, hi = np.full(12, -1.0), np.full(12, 1.0)
    if near is not None:
        # |base + s d − near|² <= r²  →  s in [s0 − w, s0 + w]
        rel = base - near
        dd = np.einsum("ij,ij->i", d, d)
        s0 = -np.einsum("ij,ij->i", rel, d) / dd
        disc = s0 * s0 - (np.einsum("ij,ij->i", rel, rel) - radius_m * radius_m) / dd
        w = np.sqrt(np.maximum(disc, 0.0))
        lo, hi = np.maximum(lo, s0 - w), np.minimum(hi, s0 + w)
        keep = (disc >= 0) & (lo <= hi)
        base, d, lo, hi = base[keep], d[keep], lo[keep], hi[keep]
    s = lo[:, None] + (_U[None, :] + 1) * 0.5 * (hi - lo)[:, None]  # (E, n)
    return (base[:, None, :] + s[:, :, None] * d[:, None, :]).reshape(-1, 3)


def rim_boxes(pos_enu_m, rot: np.ndarray, size_m: float, rim_width_m: float,
              geometry: VehicleGeometry) -> list[Obb]:
    """The four rim strips of the ring (front, rear, left, right) in the world."""
    h, w, t, zc = size_m / 2, rim_width_m, geometry.thickness_m / 2, geometry.z_centre_m
    c = h - w / 2
    body = [((c, 0, zc), (w / 2, h, t)), ((-c, 0, zc), (w / 2, h, t)),
            ((0, c, zc), (h - w, w / 2, t)), ((0, -c, zc), (h - w, w / 2, t))]
    p = np.asarray(pos_enu_m, dtype=float)
    return [Obb(p + rot @ np.array(cb, float), rot, np.array(hb, float)) for cb, hb in body]


@dataclass(frozen=True)
class PropDisc:
    """A prop's swept disc: centre and unit axis in the world, radius, half of the blade height."""

    centre: np.ndarray
    axis: np.ndarray
    radius_m: float
    half_thickness_m: float


_CIRCLE = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
_CIRCLE_CS = np.column_stack([np.cos(_CIRCLE), np.sin(_CIRCLE), np.zeros_like(_CIRCLE)])


def prop_discs(pos_enu_m, rot: np.ndarray, vehicle: TruthVehicle, size_m: float,
               geometry: VehicleGeometry) -> list[PropDisc]:
    """The four prop discs (motors 1-4) in the world, at the true vehicle's motor positions."""
    p = np.asarray(pos_enu_m, dtype=float)
    hubs = vehicle.motor_positions_m(size_m)
    axis = rot[:, 2].copy()
    z = vehicle.body.prop_z_m
    return [PropDisc(p + rot @ np.array([h[0], h[1], z]), axis, vehicle.prop_radius_m,
                     geometry.prop_thickness_m / 2) for h in hubs]


def disc_rim_points(d: PropDisc, rot: np.ndarray) -> np.ndarray:
    """Points (96, 3) on the blade volume's two rim circles, at ± half the blade height
    (``rot``: the vehicle's rotation, the disc's plane axes)."""
    ring = d.radius_m * _CIRCLE_CS @ rot.T
    up = d.half_thickness_m * rot[:, 2]
    return np.concatenate([d.centre + ring + up, d.centre + ring - up])


def disc_distance(points: np.ndarray, d: PropDisc) -> np.ndarray:
    """Distance (≤ 0: inside the blade's volume) of world points (M, 3) to a prop disc."""
    rel = points - d.centre
    axial = rel @ d.axis
    radial = np.linalg.norm(rel - axial[:, None] * d.axis, axis=1)
    out = np.hypot(np.maximum(radial - d.radius_m, 0.0), np.maximum(np.abs(axial) - d.half_thickness_m, 0.0))
    inside = (radial <= d.radius_m) & (np.abs(axial) <= d.half_thickness_m)
    return np.where(inside, -np.minimum(d.radius_m - radial, d.half_thickness_m - np.abs(axial)), out)


def _box_sd(points: np.ndarray, boxes: list[Obb]) -> np.ndarray:
    """Signed distances (B, M) of points (M, 3) to each of B boxes, in one numpy pass."""
    c = np.stack([b.centre for b in boxes])
    r = np.stack([b.rot for b in boxes])
    h = np.stack([b.half for b in boxes])
    local = np.matmul(points[None] - c[:, None], r)
    q = np.abs(local) - h[:, None]
    out = np.maximum(q, 0.0)
    return np.sqrt((out * out).sum(axis=2)) + np.minimum(q.max(axis=2), 0.0)


def _disc_d(points: np.ndarray, discs: list[PropDisc]) -> np.ndarray:
    """Distances (D, M) of points (M, 3) to each of D prop discs (≤ 0 inside the blade volume)."""
    c = np.stack([d.centre for d in discs])
    a = np.stack([d.axis for d in discs])
    rad = np.array([d.radius_m for d in discs])[:, None]
    ht = np.array([d.half_thickness_m for d in discs])[:, None]
    rel = points[None] - c[:, None]
    axial = np.einsum("dmi,di->dm", rel, a)
    radial = np.linalg.norm(rel - axial[..., None] * a[:, None], axis=2)
    out = np.hypot(np.maximum(radial - rad, 0.0), np.maximum(np.abs(axial) - ht, 0.0))
    inside = (radial <= rad) & (np.abs(axial) <= ht)
    return np.where(inside, -np.minimum(rad - radial, ht - np.abs(axial)), out)


def _all_edge_points(boxes: list[Obb]) -> np.ndarray:
    """Points along the 12 edges of every box, (B * 12 * n, 3), in one numpy pass."""
    c = np.stack([b.centre for b in boxes])                      # (B, 3)
    r = np.stack([b.rot for b in boxes])                         # (B, 3, 3)
    h = np.stack([b.half for b in boxes])                        # (B, 3)
    rt = np.transpose(r, (0, 2, 1))
    base = c[:, None] + np.matmul(_EDGE_BASE[None] * h[:, None], rt)   # (B, 12, 3)
    d = np.matmul(_EDGE_DIR[None] * h[:, None], rt)
    return (base[:, :, None] + _U[None, None, :, None] * d[:, :, None]).reshape(-1, 3)


def footprint_clearance(rim: list[Obb], props: list[PropDisc], rot: np.ndarray,
                        solids: list[Obb]) -> tuple[float, str]:
    """Smallest distance between the vehicle (rim and prop discs) and the solids, and the part
    ("ring" or "prop N") it belongs to (0: touching or overlapping). Sampled along the edges of
    the boxes and the discs' rims (sub-millimetre); near contact the rim is tested exactly (SAT)."""
    if not solids:
        return math.inf, "ring"
    rim_pts = _all_edge_points(rim)
    best = float(_box_sd(rim_pts, solids).min())
    part = "ring"
    centre = np.mean([r.centre for r in rim], axis=0)
    radius = max(float(np.linalg.norm(r.half)) + float(np.linalg.norm(r.centre - centre)) for r in rim)
    near = [edge_points(s, centre, radius + 0.2) for s in solids]
    near = np.concatenate(near) if any(len(e) for e in near) else np.zeros((0, 3))
    if len(near):
        best = min(best, float(_box_sd(near, rim).min()))
    if props:
        pts = np.stack([disc_rim_points(d, rot) for d in props])            # (4, 96, 3)
        sd = _box_sd(pts.reshape(-1, 3), solids).min(axis=0).reshape(len(props), -1).min(axis=1)
        if len(near):
            sd = np.minimum(sd, _disc_d(near, props).min(axis=1))
        k = int(np.argmin(sd))
        if sd[k] < best - 0.0005:   # a tie (the disc's tip is on the square's edge): the ring
            best, part = float(sd[k]), f"prop {k + 1}"
    # Samples are at most ~5 mm apart: close to contact, decide touching exactly for the rim.
    if best < 0.006 and part == "ring" and any(obb_overlap(r, s) for r in rim for s in solids):
        return 0.0, "ring"
    return max(best, 0.0), part


def clearance_m(rim: list[Obb], solids: list[Obb]) -> float:
    """Smallest distance between the rim and the solids (≤ 0: touching or overlapping)."""
    if any(obb_overlap(r, s) for r in rim for s in solids):
        return 0.0
    centre = np.mean([r.centre for r in rim], axis=0)
    radius = max(float(np.linalg.norm(r.half)) + float(np.linalg.norm(r.centre - centre)) for r in rim)
    rim_pts = np.concatenate([edge_points(r) for r in rim])
    best = math.inf
    for s in solids:
        best = min(best, float(signed_distance(rim_pts, s).min()))
        pts = edge_points(s, centre, radius + 0.2)
        if len(pts):
            best = min(best, min(float(signed_distance(pts, r).min()) for r in rim))
    return best


def gap_panels(gap: GapConfig) -> list[Obb]:
    """The four solid panels around a gap's opening."""
    n = np.asarray(gap.normal_enu, dtype=float)
    n /= np.linalg.norm(n)
    if abs(n[2]) > math.cos(math.radians(45)):
        u, v = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        u = u - (u @ n) * n
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
    else:
        v = np.array([0.0, 0.0, 1.0])
        u = np.cross(v, n)
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
    rot = np.column_stack([n, u, v])
    c = np.asarray(gap.centre_enu_m, dtype=float)
    hw, hh, e, ht = gap.width_m / 2, gap.height_m / 2, gap.wall_extent_m, gap.wall_thickness_m / 2
    panels = []
    for side in (-1, 1):   # beside the opening (full height incl. the corners)
        panels.append(Obb(c + u * side * (hw + e / 2), rot, np.array([ht, e / 2, hh + e])))
        panels.append(Obb(c + v * side * (hh + e / 2), rot, np.array([ht, hw, e / 2])))
    return panels


# ============================================================================ objects
def footprint_extents_m(shape: str, dims_m, rel_yaw_rad: float, height_rel_cog_m: float) -> tuple[float, float]:
    """Extents along the ring's x and y of the object's cross-section at a height from its COG."""
    a, b, c = dims_m[0] / 2, dims_m[1] / 2, dims_m[2] / 2
    cs, sn = abs(math.cos(rel_yaw_rad)), abs(math.sin(rel_yaw_rad))
    if shape == "cylinder":
        return 2 * a, 2 * a
    if shape == "ellipsoid":
        k = math.sqrt(max(0.0, 1.0 - (height_rel_cog_m / c) ** 2))
        ak, bk = a * k, b * k
        return (2 * math.hypot(ak * cs, bk * sn), 2 * math.hypot(ak * sn, bk * cs))
    return 2 * (a * cs + b * sn), 2 * (a * sn + b * cs)


@dataclass
class WorldObject:
    name: str
    shape: str
    dims_m: tuple[float, float, float]
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    support: str
    pos_enu_m: np.ndarray
    yaw_rad: float
    vel_enu_m_s: np.ndarray = field(default_factory=lambda: np.zeros(3))
    state: str = "placed"              # placed | held | falling | resting
    inside: bool = False               # its footprint was inside the ring's opening
    contact_size_m: float | None = None
    offset_body_m: np.ndarray | None = None
    rel_yaw_rad: float = 0.0
    captured_t_s: float | None = None
    released_t_s: float | None = None

    def obb(self) -> Obb:
        return Obb(self.pos_enu_m.copy(), rot_z(self.yaw_rad), np.asarray(self.dims_m) / 2)


class TrueObject(_Cfg):
    """One of the sim's true objects (sim/worlds/objects.toml)."""

    dimensions_m: tuple[float, float, float]       # full extents, z vertical
    mass_kg: float
    shape: str = "box"                             # box | cylinder (axis z, diameter x) | ellipsoid
    inertia_kg_m2: tuple[float, float, float] | None = None   # principal, about its COG; None: from the shape
    description: str = ""

    def __post_init__(self):
        _positive("object dimensions_m and mass_kg", *self.dimensions_m, self.mass_kg)
        solid_inertia(self.shape, self.dimensions_m, self.mass_kg)   # the shape is known


class _ObjectsFile(_Cfg):
    schema_version: int
    objects: dict[str, TrueObject]


OBJECTS_FILE = WORLDS_DIR / "objects.toml"


def solid_inertia(shape: str, dimensions_m, mass_kg: float) -> tuple[float, float, float]:
    """Principal inertia about the COG of a homogeneous box, z-axis cylinder or ellipsoid, from
    the semi-extents (a, b, c): box m/3 (b²+c², ...), ellipsoid m/5 (b²+c², ...), cylinder of
    radius a and half-height c: m (3a² + 4c²)/12 about x and y, m a²/2 about z."""
    a, b, c = (0.5 * float(d) for d in dimensions_m)
    k = {"box": mass_kg / 3.0, "ellipsoid": mass_kg / 5.0}.get(shape)
    if k is not None:
        return (k * (b * b + c * c), k * (a * a + c * c), k * (a * a + b * b))
    if shape == "cylinder":
        side = mass_kg * (3.0 * a * a + 4.0 * c * c) / 12.0
        return (side, side, 0.5 * mass_kg * a * a)
    raise ConfigError(f"unknown object shape {shape!r} (box, cylinder or ellipsoid)")


def true_objects(path: str | Path | None = None) -> dict[str, TrueObject]:
    """The sim's true objects by id (default sim/worlds/objects.toml)."""
    p = Path(path) if path is not None else OBJECTS_FILE
    return _true_objects(str(p))


@lru_cache(maxsize=4)
def _true_objects(path: str) -> dict[str, TrueObject]:
    try:
        doc = msgspec.convert(read_toml(Path(path)), _ObjectsFile)
    except (OSError, msgspec.ValidationError, ValueError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    if doc.schema_version != SCHEMA_VERSION:
        raise ConfigError(f"{path}: schema_version must be {SCHEMA_VERSION}")
    return doc.objects


def _make_object(cfg: ObjectConfig, catalogue: dict[str, TrueObject]) -> WorldObject:
    if cfg.object_id is not None:
        if cfg.object_id not in catalogue:
            raise ConfigError(f"object {cfg.name}: unknown object_id {cfg.object_id!r} (sim/worlds/objects.toml)")
        o = catalogue[cfg.object_id]
        shape, dims, mass = o.shape, o.dimensions_m, o.mass_kg
        inertia = o.inertia_kg_m2 or solid_inertia(shape, dims, mass)
    else:
        shape, dims, mass = cfg.shape, cfg.dimensions_m, cfg.mass_kg
        inertia = solid_inertia(shape, dims, mass)
    return WorldObject(cfg.name, shape, tuple(dims), mass, tuple(inertia), cfg.support,
                       np.asarray(cfg.pos_enu_m, dtype=float), cfg.yaw_rad)


# ============================================================================ servo with a stall
class ObstructableServo:
    """The paper's first-order size servo (eq. 13, as the Plant's internal model), plus a lower
    bound where the ring stalls against a grasped object. Use as the Plant's ``size_source``."""

    def __init__(self, model: TruthVehicle, plant_config: PlantConfig, initial_size_m: float):
        self.model, self.cfg = model, plant_config
        self.size_m = float(initial_size_m)
        self.min_size_m: float | None = None
        self.stuck = False                # fault injection: the size does not move
        self.plant: Plant | None = None

    def __call__(self) -> float:
        if self.stuck:
            return self.size_m
        target = self.plant.size_target_m if self.plant is not None else self.size_m
        rate = (target - self.size_m) / self.cfg.servo_sigma_s
        rate = max(-self.cfg.servo_max_rate_m_s, min(self.cfg.servo_max_rate_m_s, rate))
        lo = max(self.model.size_min_m, self.min_size_m or 0.0)
        self.size_m = float(min(max(self.size_m + rate * self.cfg.dt_s, lo), self.model.size_max_m))
        return self.size_m


# ============================================================================ the world
@dataclass
class GapRecord:
    name: str
    min_clearance_m: float = math.inf
    size_at_min_m: float = math.nan
    t_at_min_s: float = math.nan
    last: tuple | None = None      # (exact clearance, pos, rot, size) of the last evaluation


@dataclass(frozen=True)
class Collision:
    t_s: float
    what: str                      # "gap NAME", "object NAME" or "floor"
    pos_enu_m: tuple[float, float, float]
    size_m: float
    part: str = "ring"             # ring | prop N | feet | frame
    detail: str = ""               # why a floor contact is one (speed, tilt, part)

    @property
    def text(self) -> str:
        return f"{self.what} ({self.detail or self.part})"


def _tilt_rad(rot: np.ndarray) -> float:
    return math.acos(max(-1.0, min(1.0, float(rot[2, 2]))))


class World:
    """Solids and objects around one vehicle; see the module docstring."""

    def __init__(self, config: WorldConfig, vehicle: TruthVehicle | None = None,
                 catalogue: dict[str, TrueObject] | None = None, drop_margin_m: float = 0.005):
        """``vehicle``: the true vehicle's geometry (default the sim's, sim/truth_vehicle.toml)."""
        self.config = config
        self.model = vehicle if vehicle is not None else load_truth_vehicle()
        if not isinstance(self.model, TruthVehicle):
            raise TypeError(f"World needs the sim's TruthVehicle, not {type(self.model).__name__}")
        self.rim_width_m = self.model.body.rim_width_m
        self.drop_margin_m = drop_margin_m
        cat = catalogue if catalogue is not None else true_objects()
        self.objects = [_make_object(o, cat) for o in config.objects]
        self._gaps = [(g, gap_panels(g)) for g in config.gaps]
        self.gap_records = {g.name: GapRecord(g.name) for g in config.gaps}
        self.collisions: list[Collision] = []
        self._floor_contact: bool | None = None   # unknown until the first step
        self._prev = None                         # (lowest part, vertical speed, tilt) of the last step
        self.servo: ObstructableServo | None = None
        self._set_obstruction = None          # callable(min_size_m | None), see attach()
        self._obstruction_sent: float | None = None

    @property
    def ground_z_m(self) -> float:
        """Where the plant's origin rests on the floor: the feet are gear_height_m below it."""
        return self.config.floor_z_m + self.config.vehicle.gear_height_m

    def start_pose(self, pos_enu_m=None, yaw_rad: float | None = None) -> tuple[np.ndarray, float]:
        """The start (given, else the world's [start], else the origin), raised onto the feet."""
        st = self.config.start
        p = np.asarray(pos_enu_m if pos_enu_m is not None else (st.pos_enu_m if st else (0.0, 0.0, 0.0)), float)
        yaw = yaw_rad if yaw_rad is not None else (st.yaw_enu_rad if st else 0.0)
        p[2] = max(p[2], self.ground_z_m)
        return p, float(yaw)

    def check_start(self, pos_enu_m, yaw_rad: float, size_m: float) -> None:
        """:class:`ConfigError` when the vehicle standing there would be inside an obstacle."""
        p, _ = self.start_pose(pos_enu_m, yaw_rad)
        rot = rot_z(yaw_rad)
        rim = rim_boxes(p, rot, size_m, self.rim_width_m, self.config.vehicle)
        props = prop_discs(p, rot, self.model, size_m, self.config.vehicle)
        where = f"start position {[round(float(v), 3) for v in p]} (yaw {yaw_rad:g} rad, size {size_m:g} m)"
        for gap, panels in self._gaps:
            c, part = footprint_clearance(rim, props, rot, panels)
            if c <= 0.0:
                raise ConfigError(f"{where} is inside the wall of gap {gap.name!r} of world "
                                  f"{self.config.name!r} ({part}): choose a free start position")
        for o in self.objects:
            if any(obb_overlap(r, o.obb()) for r in rim):
                raise ConfigError(f"{where} is inside object {o.name!r} of world {self.config.name!r}: "
                                  f"choose a free start position")

    def attach(self, plant: Plant, set_obstruction=None) -> None:
        """Use an existing plant: captures stall ``set_obstruction(min_size_m | None)`` (e.g. a
        servo board's ``set_obstruction_min_size_m``), by default the plant's own size model.
        The plant's ground becomes the world's (the vehicle stands on its feet on the floor)."""
        self.servo = None
        self._set_obstruction = set_obstruction or plant.set_size_obstruction_m
        self._obstruction_sent = None
        self._use_floor(plant)

    def _use_floor(self, plant: Plant) -> None:
        import dataclasses

        plant.config = dataclasses.replace(plant.config, ground_z_m=self.ground_z_m)
        if plant.x[2] <= self.ground_z_m + 1e-6:
            plant.x[2] = self.ground_z_m
            plant.on_ground = True

    # ------------------------------------------------------------------ plant
    def make_plant(self, plant_config: PlantConfig | None = None, initial_pos_enu_m=(0.0, 0.0, 0.0),
                   initial_size_m: float | None = None, profile=None, seed: int | None = 0) -> Plant:
        """A plant whose size follows :class:`ObstructableServo` (so captures stall it): the ideal
        one, or ``profile``'s (sim/profile.py: realistic physics, truth drawn by ``seed``)."""
        from sim.plant import PlantConfig
        from sim.profile import make_plant

        cfg = plant_config or PlantConfig()
        size0 = self.model.size_max_m if initial_size_m is None else initial_size_m
        self.servo = ObstructableServo(self.model, cfg, size0)
        plant = make_plant(profile, seed, cfg, size_source=self.servo,
                           initial_size_m=size0, initial_pos_enu_m=initial_pos_enu_m)
        self.servo.plant = plant
        self._use_floor(plant)
        return plant

    @property
    def obstruction_min_size_m(self) -> float | None:
        """The size below which the ring cannot close now (a held object), for external servos."""
        held = [o.contact_size_m for o in self.objects if o.state == "held"]
        return max(held) if held else None

    # ------------------------------------------------------------------ step
    def step(self, plant: Plant) -> None:
        s = plant.state()
        rot = rotmat_from_quat(s.quat_wxyz)
        self._objects_step(plant, s, rot)
        self._sync_obstruction(plant)
        geo = self.config.vehicle
        rim = rim_boxes(s.pos_enu_m, rot, s.size_m, self.rim_width_m, geo)
        props = prop_discs(s.pos_enu_m, rot, self.model, s.size_m, geo)
        radius = math.hypot(s.size_m / 2 * math.sqrt(2), max(
            geo.thickness_m / 2 + abs(geo.z_centre_m), abs(self.model.body.prop_z_m) + geo.prop_thickness_m / 2))
        for gap, panels in self._gaps:
            rec = self.gap_records[gap.name]
            # Exact clearance only where it could be a new minimum (or a collision).
            bound = min(rec.min_clearance_m, _TRACK_CLEARANCE_M)
            if rec.last is not None:
                # No point of the vehicle moved further than this since the last exact value:
                # skip while that cannot give a contact or a new minimum (by the resolution).
                c0, p0, r0, l0 = rec.last
                moved = (float(np.linalg.norm(s.pos_enu_m - p0)) + float(np.linalg.norm(rot - r0)) * radius
                         + abs(s.size_m - l0) / math.sqrt(2))
                if c0 - moved > 0.0 and c0 - moved > bound - _TRACK_RESOLUTION_M:
                    continue
            near = [p for p in panels if float(signed_distance(s.pos_enu_m[None], p)[0]) - radius < bound]
            if not near:   # every panel is at least `bound` away
                rec.last = (bound, s.pos_enu_m.copy(), rot.copy(), s.size_m)
                continue
            c, part = footprint_clearance(rim, props, rot, near)
            rec.last = (min(c, bound), s.pos_enu_m.copy(), rot.copy(), s.size_m)
            if c < rec.min_clearance_m:
                rec.min_clearance_m, rec.size_at_min_m, rec.t_at_min_s = c, s.size_m, s.t_s
            if c <= 0.0:
                self._collide(s, f"gap {gap.name}", part)
        for o in self.objects:
            # an object inside the opening is pushed by the rim (or captured), not collided with
            if o.state in ("placed", "resting") and not o.inside:
                if float(np.linalg.norm(o.pos_enu_m - s.pos_enu_m)) > radius + 0.5 * math.hypot(*o.dims_m):
                    continue   # bounding spheres apart
                box = o.obb()
                if any(obb_overlap(r, box) for r in rim):
                    self._collide(s, f"object {o.name}")
                else:
                    hit = [k for k, d in enumerate(props) if float(
                        signed_distance(disc_rim_points(d, rot), box).min()) <= 0.0]
                    if hit:
                        self._collide(s, f"object {o.name}", f"prop {hit[0] + 1}")
        self._floor_step(plant, s, rot, rim, props)

    def lowest_part(self, pos_enu_m, rot: np.ndarray, size_m: float, rim=None, props=None) -> tuple[float, str]:
        """Height of the vehicle's lowest point and what it is: feet, frame or prop N."""
        geo = self.config.vehicle
        rim = rim if rim is not None else rim_boxes(pos_enu_m, rot, size_m, self.rim_width_m, geo)
        props = props if props is not None else prop_discs(pos_enu_m, rot, self.model, size_m, geo)
        h = size_m / 2 - 0.01
        feet = np.asarray(pos_enu_m) + (np.array([[h, h, 0], [-h, h, 0], [-h, -h, 0], [h, -h, 0]])
                                        - [0, 0, geo.gear_height_m]) @ rot.T
        best, part = float(feet[:, 2].min()), "feet"
        frame = min(float(r.centre[2] - np.abs(r.rot[2]) @ r.half) for r in rim)
        if frame < best - 1e-9:
            best, part = frame, "frame"
        sin_tilt = math.sqrt(max(0.0, 1.0 - float(rot[2, 2]) ** 2))
        for k, d in enumerate(props):
            z = float(d.centre[2]) - d.radius_m * sin_tilt - d.half_thickness_m * abs(float(rot[2, 2]))
            if z < best - 1e-9:
                best, part = z, f"prop {k + 1}"
        return best, part

    def _floor_step(self, plant: Plant, s, rot, rim, props) -> None:
        """Floor contacts: fast, tilted, or not on the feet is a collision (judged on the state
        just before the contact, since the plant levels and stops the vehicle when it lands)."""
        floor = self.config.floor_z_m
        near = s.pos_enu_m[2] - self.ground_z_m < s.size_m
        lowest, part = self.lowest_part(s.pos_enu_m, rot, s.size_m, rim, props) if near else (math.inf, "")
        contact = bool(s.on_ground) or lowest <= floor + 1e-4
        if self._floor_contact is False and contact and self._prev is not None:
            prev_part, speed, tilt = self._prev
            cfg = self.config
            why = []
            if speed > cfg.touchdown_speed_max_m_s:
                why.append(f"{speed:.2f} m/s > {cfg.touchdown_speed_max_m_s:g} m/s")
            if math.degrees(tilt) > cfg.touchdown_tilt_max_deg:
                why.append(f"tilted {math.degrees(tilt):.0f}° > {cfg.touchdown_tilt_max_deg:g}°")
            if prev_part != "feet":
                why.append(f"{prev_part} touched the floor")
            if why:
                self._collide(s, "floor", prev_part, "; ".join(why))
        self._floor_contact = contact
        self._prev = (part or "feet", float(-s.vel_enu_m_s[2]), _tilt_rad(rot))

    def _sync_obstruction(self, plant: Plant) -> None:
        min_size = self.obstruction_min_size_m
        if self.servo is not None:
            self.servo.min_size_m = min_size
        elif min_size != self._obstruction_sent:
            (self._set_obstruction or plant.set_size_obstruction_m)(min_size)
            self._obstruction_sent = min_size

    def _collide(self, s, what: str, part: str = "ring", detail: str = "") -> None:
        if not self.collisions or self.collisions[-1].what != what or s.t_s - self.collisions[-1].t_s > 0.1:
            self.collisions.append(Collision(s.t_s, what, tuple(float(x) for x in s.pos_enu_m), s.size_m,
                                             part, detail))

    def _objects_step(self, plant: Plant, s, rot: np.ndarray) -> None:
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        opening_half = (s.size_m - 2 * self.rim_width_m) / 2
        dt = plant.config.dt_s
        for o in self.objects:
            if o.state == "held":
                o.pos_enu_m = s.pos_enu_m + rot @ o.offset_body_m
                o.vel_enu_m_s = s.vel_enu_m_s.copy()
                o.yaw_rad = yaw + o.rel_yaw_rad
                if s.size_m > o.contact_size_m + self.drop_margin_m:
                    plant.attach_payload(None)
                    o.state, o.released_t_s = "falling", s.t_s
                continue
            if o.state == "falling":
                o.vel_enu_m_s = o.vel_enu_m_s + np.array([0.0, 0.0, -GRAVITY_M_S2 * dt])
                o.pos_enu_m = o.pos_enu_m + o.vel_enu_m_s * dt
                rest_z = self.config.floor_z_m + o.dims_m[2] / 2
                if o.pos_enu_m[2] <= rest_z:
                    o.pos_enu_m[2], o.vel_enu_m_s, o.state = rest_z, np.zeros(3), "resting"
                continue
            rel = rot_z(yaw).T @ (o.pos_enu_m - s.pos_enu_m)
            rel_yaw = o.yaw_rad - yaw
            h = -rel[2] + self.config.vehicle.z_centre_m   # ring plane height above the object's COG
            in_plane = abs(h) <= o.dims_m[2] / 2 - 0.01
            ex, ey = footprint_extents_m(o.shape, o.dims_m, rel_yaw, h) if in_plane else (0.0, 0.0)
            margins = opening_half - (np.abs(rel[:2]) + np.array([ex, ey]) / 2)
            if not in_plane:
                o.inside = False
            elif o.inside or np.all(margins > 0):
                o.inside = True
                if 2 * opening_half <= max(ex, ey) + 1e-6:  # touching both sides
                    self._capture(o, plant, s, rel, rel_yaw, ex, ey)
                elif np.any(margins < 0):
                    # the rim pushes the object toward the ring's centre
                    rel[:2] -= np.sign(rel[:2]) * np.maximum(-margins, 0.0)
                    o.pos_enu_m = s.pos_enu_m + rot_z(yaw) @ rel

    def _capture(self, o: WorldObject, plant: Plant, s, rel, rel_yaw: float, ex: float, ey: float) -> None:
        """The opening closed on the object (pushed to the centre of the contact axis): it is
        held and the servo stalls at its footprint."""
        off = rel.copy()
        half_open_after = max(ex, ey) / 2
        if ex >= ey:
            off[0] = 0.0
            off[1] = float(np.clip(off[1], -(half_open_after - ey / 2), half_open_after - ey / 2))
        else:
            off[1] = 0.0
            off[0] = float(np.clip(off[0], -(half_open_after - ex / 2), half_open_after - ex / 2))
        r = rot_z(rel_yaw)
        inertia = r @ np.diag(o.inertia_kg_m2) @ r.T
        o.state, o.offset_body_m, o.rel_yaw_rad = "held", off, rel_yaw
        o.contact_size_m = max(ex, ey) + 2 * self.rim_width_m
        o.captured_t_s = s.t_s
        plant.attach_payload(Payload(o.mass_kg, inertia, off, name=o.name))
        if self.servo is not None:
            self.servo.min_size_m = o.contact_size_m
            self.servo.size_m = max(self.servo.size_m, o.contact_size_m)

    # ------------------------------------------------------------------ report
    def in_area(self, obj: WorldObject, area_name: str) -> bool:
        a = next(a for a in self.config.areas if a.name == area_name)
        return all(abs(obj.pos_enu_m[i] - a.centre_enu_m[i]) <= a.size_m[i] / 2 for i in range(2))

    def min_clearance_m(self) -> float:
        return min((r.min_clearance_m for r in self.gap_records.values()), default=math.inf)

    def object(self, name: str) -> WorldObject:
        return next(o for o in self.objects if o.name == name)
