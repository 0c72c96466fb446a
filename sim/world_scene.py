"""The simulator's world (sim/worlds/*.toml) as Foxglove scene entities: walls with their
openings (the solid panels the sim collides with), the openings' frames, objects where they are
placed, and areas. Drawn by the HIL rig into its flight logs and by ``ringrotor-gs view --world``."""
from __future__ import annotations

from pathlib import Path

from onboard.interface import foxglove as fx
from onboard.interface import scene as sc
from onboard.interface.catalogue import default_catalogue


def world_entities(world, t_ns: int, prefix: str = "world") -> list[dict]:
    """Entities of a :class:`sim.world.WorldConfig` (ids ``<prefix>/...``)."""
    from sim.world import gap_panels

    out = []
    for gap in world.gaps:
        cubes = []
        for p in gap_panels(gap):
            q = sc.axes_quat(p.rot[:, 0], p.rot[:, 1], p.rot[:, 2])
            cubes.append(fx.cube(p.centre, 2 * p.half, sc.WALL_RGBA, q))
        out.append(fx.entity(t_ns, f"{prefix}/{gap.name}/wall", cubes=cubes,
                             metadata={"width_m": gap.width_m, "height_m": gap.height_m}))
        out.append(sc.opening_frame(t_ns, f"{prefix}/{gap.name}/frame", gap.centre_enu_m, gap.normal_enu,
                                    gap.width_m, gap.height_m, bar_m=0.01,
                                    label=f"{gap.name} {gap.width_m * 100:.0f} x {gap.height_m * 100:.0f} cm"))
    cat = default_catalogue()
    for obj in world.objects:
        if obj.object_id is not None and obj.object_id in cat:
            shape, dims = cat[obj.object_id].shape, cat[obj.object_id].dimensions_m
        else:
            shape, dims = obj.shape, obj.dimensions_m
        out.append(sc.object_entity(t_ns, f"{prefix}/{obj.name}", shape, dims, obj.pos_enu_m, obj.yaw_rad,
                                    label=f"{obj.name} (start)"))
    for area in world.areas:
        out.append(sc.area_entity(t_ns, f"{prefix}/{area.name}", area.centre_enu_m, area.size_m, label=area.name))
    return out


def load_world_entities(path: str | Path, t_ns: int) -> list[dict]:
    from sim.world import load_world

    return world_entities(load_world(path), t_ns)
