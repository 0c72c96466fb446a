"""The simulator's world (sim/worlds/*.toml) as Foxglove scene entities: walls with their
openings (the solid panels the sim collides with), the openings' frames, objects where they are
placed, and areas. Drawn by the HIL rig into its flight logs and by ``ringrotor-gs view --world``."""
from __future__ import annotations

from pathlib import Path

from onboard.interface import foxglove as fx
from onboard.interface import scene as sc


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
    from sim.world import true_objects

    cat = true_objects()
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


def add_world_to_log(log_path: str | Path, world_path: str | Path) -> int:
    """Draw the sim world into a flight log (the HIL rig does this after a flight: the onboard
    service never reads the sim's world). The log is rewritten with the world's entities joined
    to every ``/world`` message (and one at the start); returns the messages written."""
    import json
    import os

    from mcap.writer import CompressionType, Writer

    from onboard.service.flightlog import read_records

    log_path = Path(log_path)
    schemas, channels, messages = read_records(log_path)
    world_cid = next((cid for cid, ch in channels.items() if ch.topic == "/world"), None)
    if world_cid is None or not messages:
        return 0
    from sim.world import load_world

    t0_ns = messages[0][1]
    entities = world_entities(load_world(world_path), t0_ns)
    tmp = log_path.with_name(log_path.name + ".tmp")
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="ringrotor")
        sid = {old: w.register_schema(s.name, s.encoding, s.data) for old, s in schemas.items()}
        cid = {old: w.register_channel(c.topic, c.message_encoding, sid.get(c.schema_id, 0), c.metadata)
               for old, c in channels.items()}
        w.add_message(cid[world_cid], t0_ns, json.dumps(fx.scene_update(entities)).encode(), t0_ns, 0)
        for channel_id, t_ns, data in messages:
            if channel_id == world_cid:
                msg = json.loads(data)
                msg["entities"] = msg.get("entities", []) + entities
                data = json.dumps(msg).encode()
            w.add_message(cid[channel_id], t_ns, data, t_ns, 0)
        w.finish()
    os.replace(tmp, log_path)
    return len(messages) + 1
